"""The bus of an experiment: one Zenoh session listening on a free loopback port, with embedded
simulation agents (one or more per surface) connected to it, and/or --connect endpoints to join
agents already on a bus. Multicast scouting is off unless the caller joins a bus and asks for it."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence


@dataclass
class ExperimentBus:
    session: object
    endpoint: str
    procs: list = field(default_factory=list)

    def close(self) -> None:
        from ..local_agents import stop_agents

        stop_agents(self.procs)
        self.procs = []
        try:
            self.session.close()
        except Exception:  # noqa: BLE001
            pass


def agents_per_surface(total: int, surfaces: Sequence[str]) -> int:
    """Embedded agents per surface for `total` agents in all (at least one per surface when any)."""
    if total <= 0:
        return 0
    return max(1, total // len(surfaces))


def open_bus(surfaces: Sequence[str], per_surface: int, prefix: str, log_dir, connect: Sequence[str] = (),
             mode: str | None = None, zenoh_config: str | None = None, multicast: bool = False) -> ExperimentBus:
    """Open the experiment's session on tcp/127.0.0.1:<free port> and start `per_surface`
    simulation agents for each surface, connected to it."""
    from common.bus import BusOptions, free_tcp_port, open_session

    from ..local_agents import start_sim_agents

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    options = BusOptions(mode=mode or "peer", listen=[endpoint], connect=list(connect), config_file=zenoh_config,
                         multicast_scouting=multicast and bool(connect))
    session = open_session(options)
    bus = ExperimentBus(session, endpoint)
    try:
        for s in surfaces:
            if per_surface > 0:
                bus.procs += start_sim_agents(per_surface, s, endpoint, f"{prefix}-{s.lower()}",
                                              Path(log_dir) / f"agents-{s}")
    except Exception:
        bus.close()
        raise
    return bus
