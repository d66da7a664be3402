"""Sim-seeded runs: the first generation of `dyret evolve` / `dyret optimize --seed-from SOURCE`
starts from the front found in SOURCE (a run directory, or a terrain archive), the rest of it
sampled as usual (optimizer_agent.algorithm.seeded_population).

The seeds are chosen when the run is created and frozen in its configuration (plain numbers), so
a resumed run asks exactly the same first generation.
"""

from __future__ import annotations

from pathlib import Path

from common.errors import UserError
from common.parameters import to_genome

from .archive import Archive, spread
from .store import DB_NAME, RunStore, RunStoreError


def seeds_from(source: str | Path, surface: str | None, population: int, seed_surface: str | None = None) -> dict:
    """{"source", "surface", "genomes"} for a new run: at most `population` members of the front
    of SOURCE (a run directory, or an archive: for seed_surface, else the run's surface), spread
    along it. UserError says what is wrong and what to do."""
    source = Path(source)
    if (source / DB_NAME).is_file():
        try:
            with RunStore.open(source, readonly=True) as s:
                front = s.best_front()
                used = s.config.get("surface")
        except RunStoreError as e:
            raise UserError(f"--seed-from {source}: {e}", 2) from None
        params = [e["parameters"] for e in sorted(front, key=lambda e: -e["speed_m_per_min"])]
    elif source.is_file():
        with Archive.open(source) as a:
            used = seed_surface or surface
            have = a.surfaces()
            if used not in have:
                raise UserError(f"--seed-from {source}: the archive has no evaluations on surface {used!r} "
                                f"(it has {', '.join(have) or 'none'}); choose one with --seed-surface, or use "
                                "`dyret adapt`, which probes the terrain and picks the nearest", 2)
            params = [e.parameters for e in a.summary(used).front]
    else:
        raise UserError(f"--seed-from {source}: neither a run directory ({DB_NAME}) nor an archive file", 2)
    if not params:
        raise UserError(f"--seed-from {source}: no scored evaluation to start from", 2)
    genomes = [to_genome(p).tolist() for p in spread(params, population)]
    return {"source": str(source.resolve()), "surface": used, "genomes": genomes}
