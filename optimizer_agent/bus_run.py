"""The run loop's zenoh edge: a run's publisher over a session, and `zenoh_run`, which composes an
`EvolutionRun` with the bus dispatcher, this publisher and the run's operator queryable.

Everything that touches the session for a run is here or in `dispatcher` and `operator`; the loop
itself (`run.EvolutionRun`) only sees their interfaces.
"""

from __future__ import annotations

from typing import Callable

import zenoh

from common import keys
from common import objectives as obj
from common import messages as m
from common.edge.bus import put

from .dispatcher import Dispatcher
from .operator import OperatorService
from .run import EvolutionRun, RunSettings
from .store import RunStore


class BusRunPublisher:
    """Puts a run's status, evaluations and front on their keys (dyret/v1/runs/<run_id>/...)."""

    def __init__(self, session: zenoh.Session, run_id: str):
        self.session = session
        self.run_id = keys.check_slug(run_id, "run id")

    def status(self, status: m.RunStatus) -> None:
        put(self.session, keys.run_status(self.run_id), status)

    def evaluation(self, evaluation: m.RunEvaluation) -> None:
        put(self.session, keys.run_evaluations(self.run_id), evaluation)

    def front(self, front: m.RunFront) -> None:
        put(self.session, keys.run_front(self.run_id), front)


def zenoh_run(session: zenoh.Session, store: RunStore, settings: RunSettings,
              on_update: Callable[[EvolutionRun], None] | None = None,
              on_message: Callable[[str], None] | None = None,
              restore: Callable[[], object] | None = None) -> EvolutionRun:
    """An EvolutionRun over `session`: agents of settings.kind/surface found and fed by a
    `Dispatcher`, status/evaluations/front put on the run's keys, and the run's `operator`
    queryable served while it executes. restore: the algorithm (default: the run's NSGA-II)."""
    run: EvolutionRun | None = None

    def on_status(text: str) -> None:  # the dispatcher's news go where the run's messages go
        run.on_message(text)

    dispatcher = Dispatcher(session, kind=settings.kind, surface=settings.surface,
                            eval_timeout_s=settings.eval_timeout_s, on_status=on_status,
                            needs_energy=obj.needs_energy(store.objectives_names))
    run = EvolutionRun(store, settings, dispatcher, BusRunPublisher(session, store.run_id),
                       on_update=on_update, on_message=on_message, restore=restore)
    run.services.append(OperatorService(session, store.run_id, run))
    return run
