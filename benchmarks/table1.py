"""The paper's Table I on the simulator: Tracker vs the tuned PID and the ZN-PID (and the DreamerV2 ablation).

    OPENBLAS_NUM_THREADS=1 python benchmarks/table1.py --seeds 0 1 2 --steps 9000 --jobs 3 --out runs/table1

For each seed it trains Tracker with `tracker-lite train` (one process per run, `--jobs`
at a time), and with `--ablation` also plain DreamerV2 with the target given as part of the
observation (model.condition_on_tau=false, its learnt reward head: ac.reward_source=head). Every policy, the Ziegler-Nichols PID (the paper's
column) and the tuned PID (ZN + refinement, tuned for this plant: the shipped gains when they were
tuned for it, else `tune-pid`'s procedure run here, cached in OUT) are then evaluated on the ten
manip trajectories of the nominal manipulator simulator. The headline is Tracker / tuned PID, the
ratio of mean MSEs over seeds and trajectories, with its standard error (benchmarks/ratio.py: a
paired bootstrap over trajectories and seeds), and per seed. The Markdown table (per-trajectory MSE
in deg^2, mean +/- std over trajectories), the seeds, environment steps, wall-clock per run and this
exact command go to OUT/table1.md. Existing finished runs in OUT are reused, so an interrupted table
can be completed.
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


from ratio import fmt_ratio, ratio_with_se                  # this folder


def tuned_pid_dir(cfg, out: Path) -> Path | None:
    """Where the PID tuned for cfg's plant and fitting keeps its gains: None for the shipped file when it was
    tuned for them, else OUT/pid-tuned/ (tuned here once with tune-pid's procedure, then reused)."""
    from tracker_lite.control import GAINS_FILE, shipped_gains_path
    from tracker_lite.control.tune import same_fitting, tune_pid
    from tracker_lite.hw.factory import make_env_for
    from tracker_lite.files import atomic_write_json
    from tracker_lite.run.driver import run_episode
    if same_fitting(json.loads(shipped_gains_path(cfg).read_text()), cfg):
        return None
    d = out / "pid-tuned"
    if not (d / GAINS_FILE).is_file() or not same_fitting(json.loads((d / GAINS_FILE).read_text()), cfg):
        print(f"tuning the PID for {cfg.env.preset}/{cfg.env.participant} ...", file=sys.stderr, flush=True)
        rec = tune_pid(cfg, lambda: make_env_for(cfg, seed=0), run_episode, log=lambda m: None)
        atomic_write_json(d / GAINS_FILE, rec)
    return d


def headline(columns: dict[str, dict], pid_key: str, zn_key: str, label: str = "Tracker") -> list[str]:
    """Tracker / tuned PID over all seeds (+/- its standard error) and per seed; Tracker / ZN-PID beside."""
    runs = {k: c for k, c in columns.items() if k.startswith(label + " s")}
    per = lambda c: [t["mse"] for t in c["trajectories"]]               # noqa: E731
    tr = np.array([per(c) for c in runs.values()])                        # (S, N)
    r, se = ratio_with_se(tr, per(columns[pid_key]))
    rz, sez = ratio_with_se(tr, per(columns[zn_key]))
    seeds = ", ".join(f"{k[len(label) + 1:]} {c['mean'] / columns[pid_key]['mean']:.2f}" for k, c in runs.items())
    return [f"**{label} / tuned PID: {fmt_ratio(r, se)}** (mean MSE {tr.mean():.2f} vs {columns[pid_key]['mean']:.2f} "
            f"deg^2; +/- one standard error, paired bootstrap over the {tr.shape[1]} trajectories and {tr.shape[0]} "
            f"seed(s)); per seed: {seeds}.",
            f"{label} / ZN-PID (the paper's comparison): {fmt_ratio(rz, sez)} (ZN-PID {columns[zn_key]['mean']:.1f}; "
            f"paper: 86 vs 461, 0.19 x)."]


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
    ap.add_argument("--steps", type=int, default=9000)
    ap.add_argument("--preset", default="default")
    ap.add_argument("--set", dest="sets", action="append", default=[])
    ap.add_argument("--ablation", action="store_true", help="also train DreamerV2 with the target in the observation")
    ap.add_argument("--jobs", type=int, default=1, help="training runs at a time (one core each)")
    ap.add_argument("--out", type=Path, default=Path("runs/table1"))
    a = ap.parse_args()
    command = "OPENBLAS_NUM_THREADS=1 python " + " ".join(sys.argv)
    methods = {"Tracker": []}
    if a.ablation:
        methods["DreamerV2 (target in obs)"] = ["model.condition_on_tau=false", "ac.reward_source=head"]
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
    gains = tuned_pid_dir(eval_cfg, a.out)
    columns["ZN-PID (paper)"] = evaluate_suite(eval_cfg, "pid-zn", "manip", seed=100, controller_run_dir=gains)
    columns["tuned PID"] = evaluate_suite(eval_cfg, "pid", "manip", seed=100, controller_run_dir=gains)
    names = [t["name"] for t in next(iter(columns.values()))["trajectories"]]
    lines = headline(columns, "tuned PID", "ZN-PID (paper)")
    if a.ablation:
        lines += headline(columns, "tuned PID", "ZN-PID (paper)", "DreamerV2 (target in obs)")
    text = ["# Table I on the simulator (nominal manipulator, MSE in deg^2)", "", *lines, "", table(columns, names), "",
            f"tuned PID gains: {gains / 'pid_gains.json' if gains else 'shipped (tuned for this plant)'}", "",
            *info, "", f"Command: `{command}`", f"Evaluation seed 100 (sensor noise); training seeds {a.seeds}.", ""]
    out = a.out / "table1.md"
    out.write_text("\n".join(text))
    print("\n".join(text))


if __name__ == "__main__":
    main()
