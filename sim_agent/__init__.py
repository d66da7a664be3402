"""sim_agent package."""
