"""The run directory of `dyret adapt` (created, or resumed and checked) and the identity of the
agent it adapts on; `dyret probe-terrain` shares the agent look-up."""

from __future__ import annotations

import os
import time
from pathlib import Path

import msgspec

from common import keys
from common import messages as m
from common import objectives as obj
from common.edge.bus import RemoteError, request
from common.errors import UserError
from dyret.run_options import frozen_options, objectives_of, resumed_with
from optimizer_agent.archive import Archive
from optimizer_agent.out_dir import make_out_dir
from optimizer_agent.store import DB_NAME, RunExistsError, RunStore, RunStoreError, new_run_id, synchronous_for
from optimizer_agent.traces import default_mode as default_traces

AGENT_INFO_WAIT_S = 15.0  # an agent just started needs a moment to answer


def check_agent_id(agent_id: str) -> str:
    """agent_id if it is a slug (as keys require); else a UserError saying where to find the ids."""
    try:
        return keys.check_slug(agent_id, "agent id")
    except ValueError as e:
        raise UserError(f"--agent: {e}; `dyret status` lists the agents", exit_code=2) from None


def agent_identity(session, agent_id: str, wait_s: float = AGENT_INFO_WAIT_S) -> tuple[str, str | None]:
    """(kind, surface) of an agent on the bus, asked from it; UserError if it does not answer."""
    check_agent_id(agent_id)
    deadline, last = time.monotonic() + wait_s, "no answer"
    while time.monotonic() < deadline:
        try:
            info = request(session, keys.info(agent_id), None, m.AgentInfo, 2.0)
            return info.kind, info.surface
        except (RemoteError, TimeoutError, m.MessageError) as e:
            last = str(e)
            time.sleep(0.5)
    raise UserError(f"agent {agent_id} did not answer within {wait_s:g} s ({last}); check `dyret status` and --connect")


def open_adapt_store(args):
    """The run store of an adaptation: resumed (its settings and saved states checked: plain data,
    a damaged one is refused before anything starts) or created (never overwriting a run)."""
    # pymoo and scipy (the optimizer extra) load only here: `dyret probe-terrain`, which
    # shares agent_identity, runs without them
    from optimizer_agent.adapt import STATE_FORMAT, AdaptConfig, AdaptError, AdaptState

    if args.resume:
        try:
            with RunStore.open(args.resume, readonly=True) as store:  # checked before anything is written
                kind = store.config.get("kind", "sim")
                if "adapt" not in store.config:
                    raise UserError(f"{args.resume} is not an adaptation run; resume it with dyret evolve/optimize", 2)
                AdaptConfig.from_dict(store.config["adapt"])
                latest = store.latest_state()
                if latest is not None:
                    state = msgspec.msgpack.decode(latest[1], type=AdaptState)
                    if state.format != STATE_FORMAT or state.generation != latest[0] + 1:
                        raise AdaptError(f"state of batch {latest[0]} is {state.format!r} "
                                         f"generation {state.generation}")
            store = RunStore.open(args.resume, synchronous=synchronous_for(kind))
        except (RunStoreError, AdaptError, TypeError, msgspec.DecodeError, msgspec.ValidationError) as e:
            raise UserError(f"cannot resume {args.resume}: damaged or tampered adaptation run ({e}); nothing "
                            "was changed. Start a new one with --out", 1) from None
        return resumed_with(store, args)
    objectives = objectives_of(args)
    try:
        config = AdaptConfig(budget=args.budget, batch=args.batch,
                             seeds=args.budget // 4 if args.seeds is None else args.seeds, seed=args.seed)
    except AdaptError as e:
        raise UserError(f"bad adaptation option: {e}", 2) from None
    archive = Path(args.archive).resolve()
    Archive.open(archive).close()  # a missing or foreign archive stops here, before a run directory exists
    run_id = args.run_id or new_run_id()
    run_dir = make_out_dir(args.out or os.path.join("runs", run_id), DB_NAME, "run")
    algorithm = {"algorithm": "adapt", "population": config.batch, "generations": config.generations,
                 "seed": config.seed}
    if objectives != obj.DEFAULT:  # as AlgorithmConfig.to_dict writes them
        algorithm["objectives"] = obj.text(objectives)
    frozen = {"algorithm": algorithm, "adapt": config.to_dict(), "adapt_archive": str(archive), "kind": args.kind,
              "surface": args.surface, "distance_m": args.distance, "duration_s": args.duration,
              "traces": args.traces or default_traces(args.kind), **frozen_options(args)}
    try:
        return RunStore.create(run_dir, frozen, run_id=run_id, synchronous=synchronous_for(args.kind))
    except RunExistsError as e:
        raise UserError(f"{e} (use --resume {run_dir} or another --out)", 2) from None
    except ValueError as e:
        raise UserError(f"bad run option: {e}", 2) from None
