"""A synthetic objective and a store-backed optimisation loop (what the dispatcher does, without
Zenoh): used by the resume and crash tests, in-process and as a subprocess that gets SIGKILLed.

Run as a script: python -m tests.optimizer_agent.synthetic RUN_DIR SEED [--create] [--traces N]
It prints "ack <eval_id>" after each committed result and "done" at the end.
"""

from __future__ import annotations

import sys

import msgspec
import numpy as np

from optimizer_agent.algorithm import AlgorithmConfig
from optimizer_agent.ordering import order_genomes
from optimizer_agent.store import RunStore


def changed_state(state: dict, **change) -> bytes:
    """An algorithm state (plain data) with fields replaced (a__0__b is state["a"][0]["b"]), or removed
    when the value is None, encoded as the store keeps it: for the tampered-state tests."""
    for path, value in change.items():
        *parents, leaf = path.split("__")
        d = state
        for k in parents:
            d = d[int(k)] if isinstance(d, list) else d[k]
        if value is None:
            del d[leaf]
        else:
            d[leaf] = value
    return msgspec.msgpack.encode(state)


def objective(genome) -> tuple[float, float]:
    """Deterministic (speed m/min, stability in [-1, 0]) with a real trade-off."""
    g = np.asarray(genome)
    speed = 12.0 * float(np.mean(g[:9])) * (0.5 + g[15])
    stability = -min(1.0, float(np.mean((g[9:] - 0.3) ** 2)) + 0.05 * g[15])
    return speed, stability


def drive(store: RunStore, on_ack=None, traces_samples: int = 0, max_generations: int | None = None):
    """Continue (or start) the run in `store` to the end; returns the Evolution."""
    ev = store.restore_evolution()
    current = (0.0, 0.0)
    told = 0
    while not ev.done and (max_generations is None or told < max_generations):
        g = ev.generation
        genomes = ev.ask()
        store.start_generation(g, genomes, order_genomes(genomes, current))
        for e in store.pending(g):
            ind = store.individual(e["individual_id"])
            speed, stab = objective(ind["genome"])
            traces = {"imu_t": np.linspace(0, 10, traces_samples)} if traces_samples else None
            store.record_result(e["eval_id"], status="ok", speed_m_per_min=speed, stability=stab,
                                duration_s=10.0, distance_m=speed / 6.0, agent_id="sim-1",
                                agent_kind="sim", surface="A", started_at=1.7e9 + e["eval_index"],
                                compute_s=0.01, traces=traces)
            current = (ind["parameters"]["femur_length"], ind["parameters"]["tibia_length"])
            if on_ack:
                on_ack(e["eval_id"])
        G, O = store.objectives(g)
        ev.tell(G, O)
        store.save_state(g, ev.state_bytes())
        told += 1
    if ev.done and not store.finished:
        store.mark_finished()
    return ev


def config_dict(seed: int, generations: int = 32) -> dict:
    return {"algorithm": AlgorithmConfig(seed=seed, generations=generations).to_dict(), "surface": "A"}


def main(argv: list[str]) -> int:
    run_dir, seed = argv[0], int(argv[1])
    traces = int(argv[argv.index("--traces") + 1]) if "--traces" in argv else 0
    if "--create" in argv:
        store = RunStore.create(run_dir, config_dict(seed), run_id="synthetic")
    else:
        store = RunStore.open(run_dir)
    drive(store, on_ack=lambda eid: print("ack", eid, flush=True), traces_samples=traces)
    print("done", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
