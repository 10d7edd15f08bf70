"""The reward check of `tracker-lite eval --world-model` over every run of a Table II folder.

    OPENBLAS_NUM_THREADS=1 python benchmarks/reward_check.py --out /tmp/t2_steady

For each participant's first training and fine-tunes in OUT/runs/table2-<p>/, it drives the run's
own policy (acting noise on) for --steps env steps in the run's own fitting and prints, as a table:
the tracking offset (mean angle - target), the angle error at which the run's reward head puts
its optimum, the posterior's angle code (decoded - measured) and the head's reward RMSE
(tracker_lite.run.wm_check.reward_report). A policy learnt in imagination goes where its head
says the optimum is, so the first two columns should agree; their square is the part of the
MSE that the offset costs (docs/results.md, Table II). For a fine-tune it also drives the
fine-tuned policy in the *first* fitting (the base run's env: no re-attachment, its zero offset)
and prints the head's optimum there: a head that splits the difference between the two fittings
has optima of opposite sign in them. (A fine-tune with finetune.fitting_input, which the finetune
preset sets, acts with its fitting input c = 1 there too, as it does everywhere: this column then is
not the model's c = 0 view.)
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tracker_lite.config import load_config                  # noqa: E402
from tracker_lite.run.wm_check import policy_episodes, reward_report   # noqa: E402
from tracker_lite.run.policy import policy_from_run          # noqa: E402


def runs_of(out: Path, participant: str, match: str = "*") -> list[Path]:
    """The finished first training and fine-tunes (folder names `finetune-<match>`) of a Table II folder."""
    root = out / "runs" / f"table2-{participant}"
    found = sorted(root.glob("train-*")) + sorted(root.glob(f"finetune-{match}"))
    return [p for p in found if (p / "snapshot.npz").is_file() and (p / "summary.json").is_file()]   # finished runs


def table_parser(doc: str, match: bool = True) -> argparse.ArgumentParser:
    """The arguments every Table II diagnostic takes: --out, --participants (and --match)."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True, help="a benchmarks/table2.py output folder")
    ap.add_argument("--participants", nargs="+", default=["p1", "p2", "p3"])
    if match:
        ap.add_argument("--match", default="*", help="glob on the fine-tune folder names after 'finetune-' [*]")
    return ap


def use_table(out: Path) -> None:
    """Refuse a folder that is not a table2 output; point the users' profiles at its calibration/."""
    if not (out / "runs").is_dir():
        sys.exit(f"{out}: no runs/ folder; give the --out of a benchmarks/table2.py run")
    os.environ.update(TRACKER_LITE_CALIBRATION_DIR=str(out / "calibration"), OPENBLAS_NUM_THREADS="1")


def main() -> None:
    ap = table_parser(__doc__, match=False)
    ap.add_argument("--steps", type=int, default=3000, help="policy-driven env steps per run")
    ap.add_argument("--seed", type=int, default=1235, help="simulator seed of those episodes")
    a = ap.parse_args()
    use_table(a.out)
    print("| run | tracking offset [deg] | head's optimum [deg] | angle code bias / RMSE [deg] | head's reward RMSE "
          "| fine-tune: head's optimum in the first fitting [deg] |")
    print("|---|---|---|---|---|---|")
    for p in a.participants:
        runs = runs_of(a.out, p)
        base = next((r for r in runs if r.name.startswith("train-")), None)
        for run in runs:
            r = check(run, None, a)
            old = ""
            if run.name.startswith("finetune-") and base is not None:
                old = f"{check(run, load_config(base / 'config.json'), a)['head_optimum_deg'][0]:+.2f}"
            print(f"| {p} {run.name} | {r['tracking_bias_deg'][0]:+.2f} | {r['head_optimum_deg'][0]:+.2f} | "
                  f"{r['angle_code_bias_deg'][0]:+.2f} / {r['angle_code_rmse_deg'][0]:.2f} | {r['reward_rmse']:.1e} | {old} |",
                  flush=True)


def check(run: Path, env_of, a) -> dict:
    """reward_report of `run`'s policy driving it (acting noise on) in its own fitting, or in `env_of`'s."""
    agent, cfg = policy_from_run(run, env_of)
    return reward_report(agent, policy_episodes(agent, cfg, a.steps, a.seed))


if __name__ == "__main__":
    main()
