"""The optimizer agent: NSGA-II through pymoo's ask/tell (algorithm), the run loop (run), the dispatcher
over the bus (dispatcher), the run store (store), export and report, local simulation agents
(local_agents), the operator commands, and the paper's experiments (experiments/)."""
