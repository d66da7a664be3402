"""Fixtures for tests that cross packages: real zenoh sessions on loopback (explicit endpoints,
multicast scouting off), real simulation agents in-process or as child processes, and the tiny
archive that `dyret adapt` and `dyret course` choose from."""

from __future__ import annotations

from pathlib import Path

import pytest

from common.edge.bus import free_tcp_port, loopback_options, open_session
from tests.procs import run_dyret
from tests.waiting import wait_until

TINY_EVOLVE = ("--population", "4", "--generations", "1", "--agents", "1", "--no-rrd", "--no-report",
               "--duration", "2")


class Bus:
    """A listening session (`session`) and a factory for more sessions connected to it."""

    def __init__(self):
        self.port = free_tcp_port()
        self.endpoint = f"tcp/127.0.0.1:{self.port}"
        self.session = open_session(loopback_options(listen_port=self.port))
        self._extra = []

    def connect(self):
        s = open_session(loopback_options(connect_ports=(self.port,)))
        self._extra.append(s)
        # the link is up on both sides before declarations are relied on
        wait_until(lambda: s.zid() in set(self.session.info.peers_zid()) and self.session.zid() in set(s.info.peers_zid()),
                   10.0, what="the new session's link to the listening one")
        return s

    def close(self):
        for s in self._extra:
            s.close()
        self.session.close()


@pytest.fixture
def bus():
    b = Bus()
    yield b
    b.close()


def tiny_evolve(out: Path, surface: str, run_id: str, seed: int = 1) -> None:
    """One tiny simulated run (4 walks of 2 s) on `surface`, to its end."""
    p = run_dyret("evolve", *TINY_EVOLVE, "--seed", str(seed), "--surface", surface, "--out", str(out),
                  "--run-id", run_id, timeout_s=300)
    assert p.returncode == 0, p.stdout + p.stderr


@pytest.fixture(scope="session")
def sim_archive(tmp_path_factory) -> Path:
    """An archive of two tiny simulated runs, on A and on B (seed 1). Shared: a test that changes an
    archive changes a copy of it."""
    root = tmp_path_factory.mktemp("sim-archive")
    for s in "AB":
        tiny_evolve(root / "exp" / s, s, f"arch-{s.lower()}")
    p = run_dyret("archive", "build", str(root / "exp"), "--out", str(root / "archive.sqlite"), timeout_s=120)
    assert p.returncode == 0, p.stderr
    return root / "archive.sqlite"
