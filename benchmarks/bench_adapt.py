"""P11 over a family of unseen floors: `dyret adapt --budget 32` from a terrain archive against
NSGA-II from scratch (256 walks), on floors the archive never saw (issues 15 and 33).

1. the archive, as a user builds it: one `dyret evolve` run per surface A-D (--archive-population x
   --archive-generations, seed 100), gathered by `dyret archive build`;
2. the family: --floors floors drawn (seeded by --family-seed) around A-D by the `[family]` table of
   benchmarks/heldout_surfaces.toml (hardness, damping, friction from very slippery to grippy, the
   texture's knots of the textured ones), written as a surfaces config for the agents; --heldout
   adds named floors of that file (E, F);
3. on each floor, for each seed: `dyret adapt` (--budget walks) and `dyret evolve` from scratch
   (--population x --generations), both with that seed.

Prints per floor the ratio adapt@budget / NSGA-II@all (hypervolume, same floor and seed; the mean
over seeds and the lowest), the rank of the floor's base surface among the archive's by the
probe's terrain descriptor, then the last line
`adapt_ratio_mean=X adapt_ratio_min=Y floors=N seeds=S` (the mean and the lowest of the floors'
mean ratios). Writes benchmarks/out/bench_adapt.json (or --out).

Everything is cached under --work (default benchmarks/out/bench-adapt): the archive by its size,
each NSGA-II reference by its floor's parameters, seed and size, each adaptation also by a hash of
the method's code, comments and docstrings aside (optimizer_agent/adapt.py, surrogate.py,
archive.py, common/terrain.py), so a change of the method reruns only the adaptations. Real
processes and real MuJoCo throughout; --quick is a smoke version (one floor, one seed, tiny
budgets, 1 s walks: under a minute). --only references|adaptations fills the cache alone (two
such runs at once share the cores); --traces full keeps the result check exact.

--proposal-times (P7 for the surrogate's proposals): every adaptation's surrogate batches are
replayed from its store (the batches before each told as stored) and timed, and each replayed batch
is checked to be the stored one (the proposals are a function of the data and the seed). Prints,
before the last line, `proposal_ms_median=X proposal_ms_max=Y wall_ms_median=Z batches=N same=B`
(CPU time of one batch's ask: the GPs' fit and the proposal; the median and the largest over all
batches of all adaptations) and that time against the batch's walks (batch x duration).

Usage: python benchmarks/bench_adapt.py [--quick] [--floors 8] [--seeds 3] [--family-seed 1] [--agents 2]
       [--proposal-times]
"""

from __future__ import annotations

import argparse
import ast
import hashlib
import json
import math
import os
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import msgspec
import numpy as np

from common import messages as m
from common import run_defaults as defaults
from optimizer_agent.adapt import AdaptConfig, Adaptation, ArchiveSeeds
from optimizer_agent.archive import Archive
from optimizer_agent.store import RunStore, individual_id_for
from sim_agent.surfaces import BUILTIN, Surface, load_surfaces

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SURFACES = HERE / "heldout_surfaces.toml"
METHOD_SOURCES = ("optimizer_agent/adapt.py", "optimizer_agent/surrogate.py", "optimizer_agent/archive.py",
                  "common/terrain.py")
BASES = "ABCD"


def dyret(*args) -> None:
    p = subprocess.run([sys.executable, "-m", "dyret.cli", *map(str, args)], capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"dyret {' '.join(map(str, args[:2]))} failed ({p.returncode}):\n{p.stdout[-2000:]}{p.stderr[-2000:]}")


def finished(run_dir: Path) -> bool:
    """Whether a run directory holds a finished run (a killed one is resumed, not trusted)."""
    if not (run_dir / "run.sqlite").exists():
        return False
    with RunStore.open(run_dir, readonly=True) as s:
        return s.finished


def run_or_resume(run_dir: Path, command: str, config: Path | None, common: list, *args) -> None:
    """Run `dyret command` into run_dir, or resume it there (its agents need the surfaces config
    again: it is not frozen in the run)."""
    if not finished(run_dir):
        extra = ["--surfaces-config", config] if config else []
        if (run_dir / "run.sqlite").exists():
            dyret(command, "--resume", run_dir, *extra, *common)
        else:
            dyret(command, *args, *extra, *common, "--out", run_dir)


def hv_curve(run_dir: Path) -> list[float]:
    """Hypervolume after each counting result, in commit order."""
    with RunStore.open(run_dir, readonly=True) as s:
        return [hv for _, hv in s.hypervolume_history()]


def at(curve: list[float], n: int) -> float:
    return curve[min(n, len(curve)) - 1] if curve else 0.0


def _log_uniform(rng: np.random.Generator, span: float) -> float:
    """A factor drawn log-uniformly in [1/span, span]."""
    return math.exp(rng.uniform(-math.log(span), math.log(span)))


def draw_family(n: int, seed: int, ranges: dict) -> dict[str, dict]:
    """n floors {name: surfaces-config entry} around A-D (in turn), seeded. The friction levels are
    spread evenly over [friction_min, friction_max] and shuffled, so every family runs from very
    slippery to grippy; the knots' friction scales with the base's."""
    rng = np.random.default_rng([33, seed])
    levels = rng.permutation(np.linspace(ranges["friction_min"], ranges["friction_max"], n))
    out = {}
    for i in range(n):
        base = BUILTIN[BASES[i % 4]]
        grip = float(levels[i]) / base.friction
        spec = {"base": base.name,
                "contact_stiffness": base.contact_stiffness * _log_uniform(rng, ranges["stiffness_span"]),
                "contact_damping": base.contact_damping * _log_uniform(rng, ranges["damping_span"]),
                "friction": float(levels[i]), "friction_cross": base.friction_cross * grip}
        if base.pile_drag > 0:
            spec["pile_drag"] = base.pile_drag * _log_uniform(rng, ranges["damping_span"])
        if base.textured:
            spec |= {"knot_spacing": base.knot_spacing * _log_uniform(rng, ranges["knot_span"]),
                     "knot_height_max": max(base.knot_height_min,
                                            base.knot_height_max * _log_uniform(rng, ranges["knot_span"])),
                     "texture_friction": base.texture_friction * grip,
                     "texture_friction_cross": base.texture_friction_cross * grip,
                     "texture_seed": int(rng.integers(100, 10_000))}
        spec = {k: round(v, 6) if isinstance(v, float) else v for k, v in spec.items()}
        spec["description"] = (f"family {seed} floor {i}: around {base.name}, stiffness "
                               f"{spec['contact_stiffness']:.0f}, damping {spec['contact_damping']:.0f}, "
                               f"friction {spec['friction']:.2f}" + (", textured" if base.textured else ""))
        out[f"fam{seed}-{i}"] = spec
    return out


def parameter_vector(s: Surface) -> np.ndarray:
    """A surface's contact parameters on comparable scales: decades of stiffness and damping,
    friction in 0.5 steps, textured or not (1 or 0) and the knots' height in cm, pile drag in 3 N s/m."""
    return np.array([math.log10(s.contact_stiffness), math.log10(s.contact_damping), s.friction / 0.5,
                     float(s.textured), s.knot_height_max * 100.0 if s.textured else 0.0, s.pile_drag / 3.0])


def nearest_by_parameters(s: Surface) -> str:
    return min(BASES, key=lambda b: (float(np.linalg.norm(parameter_vector(s) - parameter_vector(BUILTIN[b]))), b))


def key_of(*parts) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()[:12]


def code_of(source: str) -> str:
    """A module's code without its comments and docstrings (the syntax tree), so that mending
    the words leaves the method's cached adaptations valid."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list) and body and isinstance(body[0], ast.Expr) \
                and isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree)


def method_key() -> str:
    return key_of(*[code_of((ROOT / p).read_text()) for p in METHOD_SOURCES])


def probe_descriptor(run_dir: Path) -> m.TerrainDescriptor | None:
    """The terrain descriptor of the adaptation's first walk (the probe)."""
    with RunStore.open(run_dir, readonly=True) as s:
        rows = [e for e in s.evaluations(generation=0) if e["individual_id"] == individual_id_for(0, 0)]
    return msgspec.convert(rows[0]["terrain"], m.TerrainDescriptor) if rows and rows[0].get("terrain") else None


def proposal_times(run_dir: Path) -> tuple[list[float], list[float], bool]:
    """(CPU s, wall s) of each surrogate batch's ask of an adaptation run, replayed from its store
    with the batches before it told as stored, and whether every replayed batch is the stored one."""
    with RunStore.open(run_dir, readonly=True) as s:
        config = AdaptConfig.from_dict(s.config["adapt"])
        ad = Adaptation(config, ArchiveSeeds(None), lambda generation: None)  # the archive phases are adopted
        cpu, wall, same = [], [], True
        for g in range(config.generations):
            stored = [x for _, x in s.asked(g)]
            if ad.phase(g) == "surrogate":
                c, w = time.process_time(), time.perf_counter()
                asked = ad.ask()
                cpu.append(time.process_time() - c)
                wall.append(time.perf_counter() - w)
                same &= len(asked) == len(stored) and all(np.array_equal(x, y) for x, y in zip(asked, stored))
            ad.adopt_asked(stored)
            ad.tell(*s.objectives(g))
    return cpu, wall, same


def reference(a, work: Path, name: str, floor_key: str, seed: int, config: Path, common: list) -> Path:
    """The run directory of NSGA-II from scratch on a floor with a seed, run unless cached."""
    ev = work / "nsga2" / f"{name}-{floor_key}-{a.population}x{a.generations}-s{seed}"
    run_or_resume(ev, "evolve", config, common, "--surface", name, "--population", a.population,
                  "--generations", a.generations, "--seed", seed, "--no-rrd")
    return ev


def adaptation(a, work: Path, method: str, archive: Path, name: str, floor_key: str, seed: int, config: Path,
               common: list) -> Path:
    """The run directory of `dyret adapt` (this method) on a floor with a seed, run unless cached."""
    ad = work / "adapt" / method / f"{name}-{floor_key}-b{a.budget}x{a.batch}-s{seed}"
    run_or_resume(ad, "adapt", config, common, "--archive", archive, "--surface", name, "--budget", a.budget,
                  "--batch", a.batch, "--seed", seed)
    return ad


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="a smoke version: 1 floor, 1 seed, tiny budgets, 1 s walks")
    ap.add_argument("--floors", type=int, default=8)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--family-seed", type=int, default=1, help="which family of floors (the held-out check: another)")
    ap.add_argument("--heldout", default="", help="named floors of heldout_surfaces.toml to add (e.g. E,F)")
    ap.add_argument("--agents", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--archive-population", type=int, default=defaults.POPULATION)
    ap.add_argument("--archive-generations", type=int, default=defaults.GENERATIONS)
    ap.add_argument("--population", type=int, default=defaults.POPULATION)
    ap.add_argument("--generations", type=int, default=defaults.GENERATIONS)
    ap.add_argument("--budget", type=int, default=32, help="the adaptation's real evaluations")
    ap.add_argument("--batch", type=int, default=4, help="the adaptation's evaluations per batch")
    ap.add_argument("--duration", type=float, default=defaults.DURATION_S, help="each walk's duration (s)")
    ap.add_argument("--traces", choices=["full", "reduced", "none"], default=None,
                    help="what the runs keep of traces (the walks are the same; full makes the result check exact)")
    ap.add_argument("--work", default=str(HERE / "out" / "bench-adapt"), help="the cache of runs (reused)")
    ap.add_argument("--out", default=str(HERE / "out" / "bench_adapt.json"))
    ap.add_argument("--only", choices=["references", "adaptations"], default=None,
                    help="only run (and cache) these runs, e.g. two at once on more cores; report nothing")
    ap.add_argument("--proposal-times", action="store_true",
                    help="also replay and time every surrogate batch of the adaptations (P7)")
    a = ap.parse_args()
    if a.floors < 1 or a.seeds < 1:
        ap.error("--floors and --seeds must be at least 1")
    if a.quick:
        a.floors, a.seeds, a.archive_population = 1, 1, 4
        a.archive_generations, a.population, a.generations, a.budget, a.batch, a.duration = 1, 4, 2, 8, 2, 1.0
    work = Path(a.work)
    common = ["--agents", a.agents, "--duration", a.duration, "--no-report",
              *(["--traces", a.traces] if a.traces else [])]
    t0 = time.time()

    archive_dir = work / f"archive-{a.archive_population}x{a.archive_generations}-{a.duration:g}s"
    archive = archive_dir / "archive.sqlite"
    if not archive.exists() and a.only != "references":
        for s in BASES:
            run_or_resume(archive_dir / "runs" / s, "evolve", None, common, "--surface", s, "--population",
                          a.archive_population, "--generations", a.archive_generations, "--seed", 100, "--no-rrd")
        dyret("archive", "build", archive_dir / "runs", "--out", archive)
    if a.only != "references":
        print(f"archive: {4 * a.archive_population * a.archive_generations} evaluations on A-D "
              f"({time.time() - t0:.0f} s)", flush=True)

    spec = tomllib.loads(SURFACES.read_text())
    floors = draw_family(a.floors, a.family_seed, spec["family"])
    floors |= {n: spec["surfaces"][n] for n in a.heldout.split(",") if n}
    config = work / f"family-{a.family_seed}-{a.floors}-{key_of(floors)}.json"  # the agents' --surfaces-config
    config.parent.mkdir(parents=True, exist_ok=True)
    config.write_text(json.dumps({"surfaces": floors}, indent=1))
    table = load_surfaces(config)
    method = method_key()
    nsga_total = a.population * a.generations
    print(f"family {a.family_seed}: {len(floors)} floors, {a.seeds} seeds; method {method}", flush=True)

    results: dict = {"config": vars(a), "method": method, "floors": {}}
    adaptations: list[Path] = []
    if a.only:
        for seed in range(1, a.seeds + 1):  # seed by seed: a partial cache covers every floor
            for name in floors:
                floor_key = key_of(table[name].parameters(), a.duration)
                if a.only == "references":
                    reference(a, work, name, floor_key, seed, config, common)
                else:
                    adaptation(a, work, method, archive, name, floor_key, seed, config, common)
        print(f"total {time.time() - t0:.0f} s")
        return 0
    with Archive.open(archive) as arch:
        for name, entry in floors.items():
            surface = table[name]
            floor_key = key_of(surface.parameters(), a.duration)
            base = entry.get("base", nearest_by_parameters(surface))
            ratios, ranks = [], []
            for seed in range(1, a.seeds + 1):
                ev = reference(a, work, name, floor_key, seed, config, common)
                ad = adaptation(a, work, method, archive, name, floor_key, seed, config, common)
                adaptations.append(ad)
                ratios.append(at(hv_curve(ad), a.budget) / max(at(hv_curve(ev), nsga_total), 1e-9))
                d = probe_descriptor(ad)
                ranking = [s for s, _ in arch.nearest(d)] if d is not None else []
                ranks.append(ranking.index(base) + 1 if base in ranking else len(BASES) + 1)
            results["floors"][name] = {"description": surface.description, "base": base,
                                       "parameter_nearest": nearest_by_parameters(surface),
                                       "ratios": ratios, "ranks": ranks}
            print(f"floor {name} ({surface.description}): adapt@{a.budget}/nsga2@{nsga_total} "
                  f"mean {np.mean(ratios):.3f} min {min(ratios):.3f} (" + " ".join(f"{r:.3f}" for r in ratios)
                  + f"); rank of {base} by the probe: " + " ".join(map(str, ranks)), flush=True)
    means = [float(np.mean(f["ratios"])) for f in results["floors"].values()]
    ranks = [r for f in results["floors"].values() for r in f["ranks"]]
    print(f"descriptor: base surface ranked first in {ranks.count(1)}/{len(ranks)} walks, mean rank "
          f"{np.mean(ranks):.2f}")
    cpu, wall, same = [], [], True
    for ad in adaptations if a.proposal_times else []:
        c, w, ok = proposal_times(ad)
        cpu, wall, same = cpu + c, wall + w, same and ok
    if cpu:
        results["proposal_s"] = {"cpu": cpu, "wall": wall, "same_as_stored": same}
        walks = a.batch * a.duration
        print(f"proposals: {len(cpu)} surrogate batches of {a.batch}; CPU per batch median "
              f"{1e3 * np.median(cpu):.1f} ms, largest {1e3 * max(cpu):.1f} ms, "
              f"{np.median(cpu) / walks:.5f} of the batch's walks ({a.batch} x {a.duration:g} s); "
              f"replayed batches the stored ones: {same}")
        print(f"proposal_ms_median={1e3 * np.median(cpu):.1f} proposal_ms_max={1e3 * max(cpu):.1f} "
              f"wall_ms_median={1e3 * np.median(wall):.1f} batches={len(cpu)} same={same}")
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(results, indent=1))
    print(f"total {time.time() - t0:.0f} s; results in {a.out}")
    print(f"adapt_ratio_mean={np.mean(means):.3f} adapt_ratio_min={min(means):.3f} floors={len(means)} seeds={a.seeds}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
