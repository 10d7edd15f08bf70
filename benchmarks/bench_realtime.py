"""Control-loop timing of `tracker-lite train --realtime` with the learner busy, and sync-vs-threaded MSE.

Runs the real command in a child process (default preset, manipulator simulator at its 100 ms
clock), then prints observation-to-command latency (median, p99, max), missed periods, the train
ratio reached, the learner's busy share, snapshot versions and the machine's load while it ran.
The learner runs in its own process; its median update time over the run is set beside the same
update benchmarked on its own (`budget.measure_update_s`, a copy of a fresh agent on a synthetic
batch, in a child process) just before and just after the run, at the same load, with
--bench-updates N (N updates each time).
With --compare-sync it then trains the synchronous loop for the same number of env steps and the
same number of updates (train.train_ratio = the ratio the threaded run reached) and prints both
runs' suite MSE.

    python benchmarks/bench_realtime.py --minutes 10 --compare-sync
    python benchmarks/bench_realtime.py --minutes 1 --preset debug      # a quick look
    python benchmarks/bench_realtime.py --minutes 2 --rt-priority 0     # without SCHED_FIFO, to compare
    python benchmarks/bench_realtime.py --minutes 10 --bench-updates 60 # in-run update time against the benchmark
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CLI = "from tracker_lite.cli import main; main()"
BENCH = """import json, statistics, sys, time
from tracker_lite.config import make_config
from tracker_lite.control import build_pid
from tracker_lite.control.pid import PIDLaw
from tracker_lite.model.agent import Agent
from tracker_lite.run.budget import synthetic_batch
from tracker_lite.run.driver import training_trajectories
cfg = make_config(sys.argv[1], json.loads(sys.argv[3]))
pid = (PIDLaw.make(build_pid(cfg).gains, 1, 2, cfg.env.p_limit_kpa, cfg.env.control_period_s)
       if cfg.ac.controller == "tracker+pid" else None)
agent = Agent(cfg, training_trajectories(cfg, 0), seed=0, pid=pid)
batch = synthetic_batch(cfg, agent.d)
agent.train(batch)
wall, cpu = [], []
for _ in range(int(sys.argv[2])):
    t0, c0 = time.perf_counter(), time.thread_time()
    agent.train(batch)
    wall.append(time.perf_counter() - t0)
    cpu.append(time.thread_time() - c0)
print(1e3 * statistics.median(wall), 1e3 * statistics.median(cpu))
"""


def bench_update_ms(preset: str, updates: int, sets: list[str]) -> tuple[float, float]:
    """Median (wall, CPU) ms of one full learner update of the run's config (preset and --set) in a child process."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS=os.environ.get("OPENBLAS_NUM_THREADS", "1"))
    over = json.dumps(dict(kv.split("=", 1) for kv in sets))
    out = subprocess.run([sys.executable, "-c", BENCH, preset, str(updates), over], env=env, capture_output=True,
                         text=True, check=True).stdout.split()
    return float(out[-2]), float(out[-1])


def other_load() -> str:
    """Load average and the busiest processes not belonging to this benchmark."""
    mine = {os.getpid()}
    try:
        out = subprocess.run(["ps", "-eo", "pid,ppid,pcpu,args", "--sort=-pcpu"], capture_output=True, text=True).stdout
    except OSError:
        return f"load average {os.getloadavg()}"
    rows = []
    for line in out.splitlines()[1:]:
        pid, ppid, pcpu, args = line.split(None, 3)
        if int(pid) in mine or int(ppid) in mine or float(pcpu) < 5.0:
            continue
        rows.append(f"{float(pcpu):5.1f}% {args[:90]}")
    return "load average %.2f %.2f %.2f; " % os.getloadavg() + ("; ".join(rows[:5]) or "nothing else busy")


def fmt(x, spec: str = ".2f") -> str:
    return "n/a" if x is None else format(x, spec)


def run_cli(args: list[str], log_path: Path) -> float:
    env = dict(os.environ, OPENBLAS_NUM_THREADS=os.environ.get("OPENBLAS_NUM_THREADS", "1"))
    t0 = time.monotonic()
    with open(log_path, "w") as log:
        rc = subprocess.run([sys.executable, "-c", CLI, *args], env=env, stdout=log, stderr=subprocess.STDOUT).returncode
    if rc != 0:
        sys.exit(f"`tracker-lite {' '.join(args)}` failed (exit {rc}); see {log_path}")
    return time.monotonic() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--preset", default="default")
    ap.add_argument("--ratio-cap", type=float, default=1.0,
                    help="train.train_ratio of the threaded run; above what the learner reaches keeps it busy")
    ap.add_argument("--rt-priority", type=int, default=None,
                    help="train.rt_priority of the collector thread (0: normal scheduling) [default: the config's]")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="extra config override for the threaded run (repeatable)")
    ap.add_argument("--compare-sync", action="store_true")
    ap.add_argument("--bench-updates", type=int, default=0,
                    help="benchmark this many updates before and after the run, beside the in-run update time [0: no]")
    ap.add_argument("--out", type=Path, default=None, help="where the runs go [default: a temp dir]")
    a = ap.parse_args()
    out = a.out or Path(tempfile.mkdtemp(prefix="bench-realtime-"))
    out.mkdir(parents=True, exist_ok=True)
    threaded = out / "threaded"
    print(f"machine: {os.cpu_count()} cores; before: {other_load()}", flush=True)
    args = ["train", "--preset", a.preset, "--realtime", "--minutes", str(a.minutes), "--run-dir", str(threaded),
            "--set", f"train.train_ratio={a.ratio_cap}"]
    if a.rt_priority is not None:
        args += ["--set", f"train.rt_priority={a.rt_priority}"]
    for kv in a.sets:
        args += ["--set", kv]
    before = bench_update_ms(a.preset, a.bench_updates, a.sets) if a.bench_updates > 0 else None
    if before is not None:
        print(f"benchmark before: update {before[0]:.1f} ms wall, {before[1]:.1f} ms CPU (medians of {a.bench_updates}); "
              f"{other_load()}", flush=True)
    print(f"running: tracker-lite {' '.join(args)}", flush=True)
    wall = run_cli(args, out / "threaded.log")
    print(f"after: {other_load()}", flush=True)
    s = json.loads((threaded / "summary.json").read_text())
    recs = [json.loads(x) for x in (threaded / "metrics.jsonl").read_text().splitlines()]
    prog = [r for r in recs if "control/latency_p99_ms" in r]
    t = s["timing"]
    print(f"threaded: {s['env_steps']} env steps in {wall / 60:.1f} min, {s['updates']} updates, ratio reached "
          f"{fmt(s['ratio_reached'], '.3f')} (cap {a.ratio_cap:g}), learner busy {fmt(s['learner_busy'] and 100 * s['learner_busy'], '.0f')}% of the time "
          f"after prefill, {s['snapshots_published']} snapshots published, {s['snapshot_swaps']} swapped in")
    print(f"control loop: latency median {fmt(t['median_ms'])} ms, p99 {fmt(t['p99_ms'])} ms, max {fmt(t['max_ms'])} ms "
          f"over {t['n']} steps; missed periods {t['missed']}")
    if prog:
        worst = max(prog, key=lambda r: r.get("control/latency_p99_ms") or 0)
        ages = [r["policy/age_s"] for r in prog if r.get("policy/age_s") is not None]
        print(f"worst p99 of {len(prog)} report intervals {fmt(worst.get('control/latency_p99_ms'))} ms at step {worst['step']}; "
              f"snapshot age at reports: max {max(ages) if ages else float('nan'):.1f} s")
    in_run, in_cpu = s.get("learner_update_ms"), s.get("learner_update_cpu_ms")
    print(f"learner process: median update {fmt(in_run, '.1f')} ms wall, {fmt(in_cpu, '.1f')} ms CPU over the run",
          flush=True)
    if before is not None:
        after = bench_update_ms(a.preset, a.bench_updates, a.sets)
        print(f"benchmark after: update {after[0]:.1f} ms wall, {after[1]:.1f} ms CPU; {other_load()}", flush=True)
        for i, what, mine in ((0, "wall", in_run), (1, "CPU", in_cpu)):
            mean = (before[i] + after[i]) / 2
            print(f"in-run / benchmark, {what} time: {fmt(mine and mine / mean, '.2f')}x against the mean of before and "
                  f"after ({mean:.1f} ms; {fmt(mine and mine / before[i], '.2f')}x before, "
                  f"{fmt(mine and mine / after[i], '.2f')}x after)", flush=True)
    print(f"threaded eval MSE {s['eval_mse_mean']:.1f} +/- {s['eval_mse_std']:.1f} deg^2", flush=True)
    if not a.compare_sync:
        return
    sync = out / "sync"
    ratio = max(1e-3, s["updates"] / max(1, s["env_steps"] - json.loads((threaded / "config.json").read_text())["train"]["prefill_steps"]))
    args = ["train", "--preset", a.preset, "--steps", str(s["env_steps"]), "--run-dir", str(sync),
            "--set", f"train.train_ratio={ratio:.4f}"]
    print(f"running: tracker-lite {' '.join(args)}", flush=True)
    wall = run_cli(args, out / "sync.log")
    ss = json.loads((sync / "summary.json").read_text())
    print(f"sync: {ss['env_steps']} env steps, {ss['updates']} updates in {wall / 60:.1f} min; "
          f"eval MSE {ss['eval_mse_mean']:.1f} +/- {ss['eval_mse_std']:.1f} deg^2")
    diffs = [a_["mse"] - b_["mse"] for a_, b_ in zip(s["eval"]["trajectories"], ss["eval"]["trajectories"])]
    mean = sum(diffs) / len(diffs)
    sd = (sum((d - mean) ** 2 for d in diffs) / max(1, len(diffs) - 1)) ** 0.5
    print(f"threaded - sync, per trajectory: mean {mean:.1f} deg^2, std {sd:.1f} over {len(diffs)} trajectories "
          f"(standard error {sd / len(diffs) ** 0.5:.1f})")
    print(f"runs in {out}")


if __name__ == "__main__":
    main()
