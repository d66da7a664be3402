"""The dispatcher takes an agent's state naming the evaluation it runs as news of that job and of
the jobs queued behind it there (so none of them is polled), never of the jobs before it."""

from __future__ import annotations

from common import messages as m
from common.parameters import mid_parameters
from optimizer_agent.dispatcher import AgentEntry, Job, _news_from_state


def _job(k: int) -> Job:
    return Job(m.EvaluationRequest(eval_id=f"e{k}", run_id="r", individual_id=f"g000-i{k:02d}",
                                   parameters=mid_parameters()), agent_id="sim-1", last_progress=1.0)


def _agent(jobs: list[Job]) -> AgentEntry:
    info = m.AgentInfo(agent_id="sim-1", kind="sim", surface="A", parameter_space="p", parameters=[],
                       limits=m.EvaluationLimits(), can_self_reset=True, software_version="t")
    return AgentEntry("sim-1", info, jobs=jobs)


def test_a_state_naming_a_job_refreshes_it_and_those_queued_behind_it():
    jobs = [_job(k) for k in range(4)]
    jobs[3].submitting = True  # its submit's answer is not in yet: the submit's timeout answers for it
    _news_from_state(_agent(jobs), "e1")
    assert [j.last_progress > 1.0 for j in jobs] == [False, True, True, False]


def test_a_state_naming_no_job_of_ours_refreshes_none():
    jobs = [_job(k) for k in range(2)]
    for eval_id in (None, "another-run-e7"):
        _news_from_state(_agent(jobs), eval_id)
        assert [j.last_progress for j in jobs] == [1.0, 1.0]
