"""What each world model of a Table II folder gets right: open-loop error and the response to the action.

    OPENBLAS_NUM_THREADS=1 python benchmarks/model_check.py --out /tmp/t2_steady_s1 --participants p1

For each participant's first training and fine-tunes in OUT/runs/table2-<p>/ (--match narrows the
fine-tunes by a glob), in the run's own fitting:
- the open-loop angle RMSE of the model's prior at 1, 5 and 20 steps, on episodes the run's own
  policy drives (acting noise on; tracker_lite.run.wm_check.model_rollouts);
- the action response (tracker_lite.run.wm_check.action_response): hold the action, or the action
  with one muscle raised by --delta, for --hold steps, in the simulator and in the model, and compare
  the angle changes. "slope" is the least-squares slope of the model's change on the simulator's
  (1: right on average), "err" the RMSE of their difference relative to the simulator's RMS.
After the first fine-tune of each re-fitting, the row "first model here" is the first training's
model and policy in that fitting: how far the re-fitting moved the plant from what the base run learnt.
"""
from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tracker_lite.config import load_config                  # noqa: E402
from tracker_lite.run.wm_check import (action_response, model_rollouts, policy_episodes,   # noqa: E402
                                         rmse_at, windows)
from tracker_lite.run.policy import policy_from_run          # noqa: E402
from reward_check import runs_of, table_parser, use_table    # noqa: E402  (this folder: the same runs)

HORIZONS = (1, 5, 20)


def check(run: Path, env_of: Path | None, a) -> str:
    """One table row's figures: open-loop RMSE at HORIZONS, then slope / err per muscle."""
    agent, cfg = policy_from_run(run, None if env_of is None else load_config(env_of / "config.json"))
    eps = policy_episodes(agent, cfg, a.steps, a.seed)
    wins = windows(eps, 10, max(HORIZONS), 5)
    rm = rmse_at(model_rollouts(agent, eps, wins, 10, max(HORIZONS)), eps, wins, horizons=HORIZONS)
    resp = action_response(agent, cfg, episodes=a.episodes, hold=a.hold, delta=a.delta, seed=a.seed + 1)
    cells = [f"{rm[k]:.2f}" for k in HORIZONS]
    cells += [f"{mu['slope']:.2f} / {mu['rel_error']:.2f} ({mu['sim'].mean():+.1f} deg)" for mu in resp["muscles"]]
    return " | ".join(cells)


def main() -> None:
    ap = table_parser(__doc__)
    ap.add_argument("--steps", type=int, default=2000, help="policy-driven env steps for the open-loop check")
    ap.add_argument("--episodes", type=int, default=4, help="episodes of the action-response check")
    ap.add_argument("--hold", type=int, default=3, help="steps the (perturbed) action is held")
    ap.add_argument("--delta", type=float, default=0.3, help="perturbation in action units (0.3 = 15 %% of the limit)")
    ap.add_argument("--seed", type=int, default=4321)
    a = ap.parse_args()
    use_table(a.out)
    print(f"| run | open-loop RMSE [deg] at {' / '.join(map(str, HORIZONS))} steps | flexor: slope / err (sim change) "
          f"| extensor: slope / err (sim change) |")
    print("|---|---|---|---|")
    for p in a.participants:
        runs = runs_of(a.out, p, a.match)
        base = next((r for r in runs if r.name.startswith("train-")), None)
        fittings_done = set()
        for run in runs:
            print(f"| {p} {run.name} | {check(run, None, a)} |", flush=True)
            fitting = run.name.split("-")[1]                                  # finetune-r<R>-...: re-fitting R
            if run.name.startswith("finetune-") and base is not None and fitting not in fittings_done:
                fittings_done.add(fitting)                                    # once per re-fitting
                print(f"| {p} first model here ({fitting}) | {check(base, run, a)} |", flush=True)


if __name__ == "__main__":
    main()
