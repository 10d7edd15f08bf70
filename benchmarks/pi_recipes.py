"""What each candidate recipe costs the learner, side by side, and the Pi budget it leaves.

    OPENBLAS_NUM_THREADS=1 python benchmarks/pi_recipes.py [--rounds 5] [--updates 5]
    OPENBLAS_NUM_THREADS=1 python benchmarks/pi_recipes.py --candidate "h25=ac.horizon=25" --candidate ...

Each candidate is the default preset with a few overrides (the imagination horizon, the start
states, the update ratio). One process builds an agent per candidate; the rounds take turns, one
block of full updates (`budget.measure_update_s`: world model + actor-critic on a synthetic batch,
on a copy of the agent) per candidate per round, so the ratio to the default measured seconds apart
is the figure, not either absolute time (the machine is shared).

The Pi columns scale the default's quiet-core update (docs/results.md, "Learner speed": 9ae33cf's
88.7 ms over today's measured speed-up) by each candidate's ratio, then by run/budget.py's
PI_CORE_SPEED; a candidate's updates per step are held against its own train.train_ratio. Cost
only: whether a candidate keeps the control figures is the held-out evaluation's question.
"""
from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")              # before numpy is imported: one BLAS thread

import argparse  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tracker_lite.config import make_config  # noqa: E402
from tracker_lite.control import build_pid  # noqa: E402
from tracker_lite.control.pid import PIDLaw  # noqa: E402
from tracker_lite.model.agent import Agent  # noqa: E402
from tracker_lite.run.budget import PI_CORE_SPEED, measure_update_s  # noqa: E402
from tracker_lite.run.driver import training_trajectories  # noqa: E402

QUIET_DEFAULT_MS = (20.1 + 68.6) / 1.73          # today's default update on a quiet dev core (docs/results.md)
CANDIDATES = {
    "default (H 50, 64 starts, ratio 0.5)": {},
    "horizon 15": {"ac.horizon": 15},
    "horizon 25": {"ac.horizon": 25},
    "32 start states": {"ac.start_states": 32},
    "horizon 25, 32 starts": {"ac.horizon": 25, "ac.start_states": 32},
    "ratio 0.25": {"train.train_ratio": 0.25},
    "tracker+pid (its residual_horizon 15)": {"ac.controller": "tracker+pid"},
}


def parse_candidate(text: str) -> tuple[str, dict]:
    """'name=key=value,key=value' -> (name, overrides)."""
    name, _, rest = text.partition("=")
    over = dict(kv.split("=", 1) for kv in rest.split(",") if kv)
    if not name or not over:
        raise SystemExit(f"--candidate {text!r}: give NAME=key=value[,key=value...]")
    return name, over


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--updates", type=int, default=5, help="updates per block (median) [5]")
    ap.add_argument("--candidate", action="append", default=[], help="NAME=key=value[,key=value] (repeatable; "
                    "replaces the built-in list, the default always comes first)")
    args = ap.parse_args()
    cands = dict(CANDIDATES) if not args.candidate else {"default": {}, **dict(map(parse_candidate, args.candidate))}
    agents = {}
    for name, over in cands.items():
        cfg = make_config("default", {k: str(v) for k, v in over.items()})
        pid = (PIDLaw.make(build_pid(cfg).gains, 1, 2, cfg.env.p_limit_kpa, cfg.env.control_period_s)
               if cfg.ac.controller == "tracker+pid" else None)       # the preset's shipped gains
        agents[name] = (cfg, Agent(cfg, training_trajectories(cfg, 0), seed=0, pid=pid))
    times = {name: [] for name in cands}
    for _ in range(args.rounds):
        for name, (_, agent) in agents.items():
            times[name].append(1e3 * measure_update_s(agent, args.updates))
    base = times[next(iter(cands))]
    cores = list(PI_CORE_SPEED)
    print(f"{args.rounds} rounds, {args.updates} updates per block, one thread; load average "
          f"{os.getloadavg()[0]:.1f}")
    print(f"| candidate | update ms, this run: median [min - max] | / default, per round | quiet-core ms | "
          + " | ".join(f"{c} upd/step (needs)" for c in cores) + " |")
    print("|---|---|---|---|" + "---|" * len(cores))
    for name, ts in times.items():
        cfg = agents[name][0]
        r = [t / b for t, b in zip(ts, base)]
        quiet = QUIET_DEFAULT_MS * statistics.median(r)
        pis = [f"{cfg.env.control_period_s / (quiet / 1e3 / PI_CORE_SPEED[c]):.2f} ({cfg.train.train_ratio:g})"
               for c in cores]
        print(f"| {name} | {statistics.median(ts):.1f} [{min(ts):.1f} - {max(ts):.1f}] | {statistics.median(r):.2f} "
              f"[{min(r):.2f} - {max(r):.2f}] | {quiet:.1f} | " + " | ".join(pis) + " |", flush=True)


if __name__ == "__main__":
    main()
