"""The paper's Table I on the simulator: Tracker vs ZN-tuned PID (and the DreamerV2 ablation).

    OPENBLAS_NUM_THREADS=1 python benchmarks/table1.py --seeds 0 1 2 --steps 24000 --out runs/table1

For each seed it trains Tracker with `tracker-lite train` (one process per run, `--jobs`
at a time), and with `--ablation` also plain DreamerV2 with the target given as part of the
observation (model.condition_on_tau=false). Every policy, the Ziegler-Nichols PID and the
refined PID are then evaluated on the ten manip trajectories of the nominal manipulator
simulator. The Markdown table (per-trajectory MSE in deg^2, mean +/- std over trajectories),
the seeds, environment steps, wall-clock per run and this exact command go to OUT/table1.md.
Existing finished runs in OUT are reused, so an interrupted table can be completed.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from tracker_lite.config import make_config, parse_set
from tracker_lite.run.evaluate import evaluate_suite
from tracker_lite.run.policy import policy_from_run
from tracker_lite.run.evaluate import evaluate_policy


def train_cmd(run_dir: Path, seed: int, steps: int, preset: str, sets: list[str]) -> list[str]:
    cmd = [sys.executable, "-m", "tracker_lite.cli", "train", "--preset", preset, "--steps", str(steps),
           "--seed", str(seed), "--run-dir", str(run_dir)]
    for s in sets:
        cmd += ["--set", s]
    return cmd


def run_all(jobs: list[tuple[Path, list[str]]], parallel: int) -> None:
    """Run the training commands, `parallel` at a time, logging each to RUN/train.log."""
    pending, running = list(jobs), []
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    while pending or running:
        while pending and len(running) < parallel:
            run_dir, cmd = pending.pop(0)
            run_dir.mkdir(parents=True, exist_ok=True)
            log = open(run_dir / "train.log", "w")
            print(f"start {' '.join(cmd)}", file=sys.stderr, flush=True)
            running.append((subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env), run_dir, log))
        time.sleep(5)
        for item in list(running):
            proc, run_dir, log = item
            if proc.poll() is not None:
                log.close()
                running.remove(item)
                status = "done" if proc.returncode == 0 else f"FAILED ({proc.returncode}); see {run_dir / 'train.log'}"
                print(f"{run_dir.name}: {status}", file=sys.stderr, flush=True)


def table(columns: dict[str, dict], names: list[str]) -> str:
    heads = list(columns)
    lines = ["| trajectory | " + " | ".join(heads) + " |", "|---|" + "---|" * len(heads)]
    for i, n in enumerate(names):
        lines.append(f"| {n} | " + " | ".join(f"{columns[h]['trajectories'][i]['mse']:.1f}" for h in heads) + " |")
    lines.append("| **mean +/- std** | " + " | ".join(f"**{columns[h]['mean']:.1f} +/- {columns[h]['std']:.1f}**"
                                                     for h in heads) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--steps", type=int, default=24000)
    ap.add_argument("--preset", default="default")
    ap.add_argument("--set", dest="sets", action="append", default=[])
    ap.add_argument("--ablation", action="store_true", help="also train DreamerV2 with the target in the observation")
    ap.add_argument("--jobs", type=int, default=1, help="training runs at a time (one core each)")
    ap.add_argument("--out", type=Path, default=Path("runs/table1"))
    a = ap.parse_args()
    command = "OPENBLAS_NUM_THREADS=1 python " + " ".join(sys.argv)
    methods = {"Tracker": []}
    if a.ablation:
        methods["DreamerV2 (target in obs)"] = ["model.condition_on_tau=false"]
    runs, jobs = {}, []
    for label, extra in methods.items():
        for s in a.seeds:
            tag = "tracker" if label == "Tracker" else "dreamer-obs"
            run_dir = a.out / f"{tag}-s{s}"
            runs[(label, s)] = run_dir
            if not (run_dir / "summary.json").is_file():
                jobs.append((run_dir, train_cmd(run_dir, s, a.steps, a.preset, a.sets + extra)))
    run_all(jobs, a.jobs)

    eval_cfg = make_config("default", parse_set(a.sets))
    columns, info = {}, []
    for (label, s), run_dir in runs.items():
        summ = json.loads((run_dir / "summary.json").read_text())
        agent, pcfg = policy_from_run(run_dir, eval_cfg)
        res = evaluate_policy(pcfg, agent, None, seed=100)
        columns[f"{label} s{s}"] = res
        info.append(f"- {label} seed {s}: {summ['env_steps']} env steps, {summ['updates']} updates, "
                    f"{summ['wall_s'] / 60:.1f} min wall-clock, run `{run_dir}`")
    for name in ("pid-zn", "pid"):
        columns["ZN-PID" if name == "pid-zn" else "PID (ZN + refined)"] = evaluate_suite(eval_cfg, name, "manip", seed=100)
    names = [t["name"] for t in next(iter(columns.values()))["trajectories"]]
    tr = [c["mean"] for k, c in columns.items() if k.startswith("Tracker")]
    zn = columns["ZN-PID"]["mean"]
    text = ["# Table I on the simulator (nominal manipulator, MSE in deg^2)", "", table(columns, names), "",
            f"Tracker mean over seeds: {np.mean(tr):.1f} deg^2 = {np.mean(tr) / zn:.2f} x the ZN-PID's {zn:.1f} "
            f"(paper: 86 vs 461, 0.19 x); refined PID {columns['PID (ZN + refined)']['mean']:.1f}.", "",
            *info, "", f"Command: `{command}`", f"Evaluation seed 100 (sensor noise); training seeds {a.seeds}.", ""]
    out = a.out / "table1.md"
    out.write_text("\n".join(text))
    print("\n".join(text))


if __name__ == "__main__":
    main()
