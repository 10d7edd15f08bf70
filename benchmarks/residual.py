"""The residual controller (tracker+pid) beside the PID tuned for each plant, per type of target.

    OPENBLAS_NUM_THREADS=1 python benchmarks/residual.py --preset manip --participants nominal --seeds 0 1 2 \
        --steps 9000 --out runs/residual-manip                                 # Table I
    OPENBLAS_NUM_THREADS=1 python benchmarks/residual.py --preset finger --participants p1 p2 p3 pf \
        --seeds 0 --steps 12000 --at 6000 --out runs/residual-finger           # the finger participants
    OPENBLAS_NUM_THREADS=1 python benchmarks/residual.py --preset finger --participants rfric0 ... rfric9 \
        --seeds 0 --steps 12000 --out runs/residual-unseen                     # unseen, with joint friction

For each participant the PID is tuned for that plant (the shipped gains when they were tuned for it,
else tune-pid's offline procedure, run once and kept in OUT/pid-<participant>/), and a copy of those
gains is put in each run directory before it trains, so the residual learns on the strongest PID a
user of that finger has. Each run is `tracker-lite train --controller tracker+pid` (one process per
run, `--jobs` at a time; finished runs in OUT are reused). The trained residual and that PID are then
evaluated on the same seeds (the PID with the run's own copy of its gains, the residual's base): on the typed set (task/typed.py; two trajectories of each of five types)
and on the preset's suite. Each run's selection (run/select.py: where real episodes saw the residual beat its PID) is
made again here with this code, as `train` makes it at the end, and the residual is also scored without it ("ungated"). `--at N` also evaluates the checkpoint after N env steps.

Printed and written to OUT/residual.md: per run and type the MSE of both and their ratio, the typed
set's mean ratio and the suite's, the residual's mean |size| on fast sines (kPa), the cells above 1.0
and this command.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

from tracker_lite.config import make_config, parse_set
from tracker_lite.control import GAINS_FILE, shipped_gains_path
from tracker_lite.control.tune import same_fitting, tune_pid
from tracker_lite.files import atomic_write_json
from tracker_lite.hw.factory import make_env_for
from tracker_lite.model.agent import Agent
from tracker_lite.run.controllers import residual_base
from tracker_lite.run.driver import run_episode, training_trajectories
from tracker_lite.run.evaluate import TYPED, evaluate_suite
from tracker_lite.run.policy import PolicyController, policy_from_run
from tracker_lite.run.select import select_run
from tracker_lite.task.suites import suite_for
from tracker_lite.task.typed import TYPES

from table1 import run_all                                   # this folder

EVAL_SEED = 100


def tuned_gains(cfg, out: Path) -> Path:
    """The gains file of the PID tuned for cfg's plant: the shipped one if it was tuned for it, else tuned here once."""
    shipped = shipped_gains_path(cfg)
    if same_fitting(json.loads(shipped.read_text()), cfg):
        return shipped
    path = out / f"pid-{cfg.env.participant}" / GAINS_FILE
    if not path.is_file() or not same_fitting(json.loads(path.read_text()), cfg):
        print(f"tuning the PID for {cfg.env.preset}/{cfg.env.participant} ...", file=sys.stderr, flush=True)
        atomic_write_json(path, tune_pid(cfg, lambda: make_env_for(cfg, seed=0), run_episode, log=lambda m: None))
    return path


def train_cmd(run_dir: Path, cfg_preset: str, participant: str, seed: int, steps: int, sets: list[str]) -> list[str]:
    cmd = [sys.executable, "-m", "tracker_lite.cli", "train", "--preset", cfg_preset, "--participant", participant,
           "--steps", str(steps), "--seed", str(seed), "--controller", "tracker+pid", "--run-dir", str(run_dir)]
    for s in sets:
        cmd += ["--set", s]
    return cmd


def checkpoint_policy(run_dir: Path, cfg, steps: int):
    """A PolicyController over the run's checkpoint after `steps` env steps (its deployed actor)."""
    from tracker_lite.config import load_config
    rcfg = load_config(run_dir / "config.json")
    agent = Agent(rcfg, training_trajectories(rcfg, rcfg.train.seed), seed=rcfg.train.seed,
                  pid=residual_base(rcfg, run_dir))
    agent.restore(run_dir / "checkpoints" / f"ckpt-{steps:08d}.npz")
    make = lambda c, run_dir=None, env=None: PolicyController(agent, rcfg.env.p_limit_kpa)   # noqa: E731
    make.label = f"tracker+pid @{steps}"
    return make


def ungated_policy(run_dir: Path, cfg):
    """A PolicyController factory over the run's snapshot without its evidence (the residual wherever its envelope lets
    it act), to show what the selection keeps and what it gives up."""
    pol, rcfg = policy_from_run(run_dir, cfg)
    pol.evidence = None
    make = lambda c, run_dir=None, env=None: PolicyController(pol, rcfg.env.p_limit_kpa)   # noqa: E731
    make.label = "tracker+pid ungated"
    return make


def evaluate_pair(cfg, controller, gains_dir: Path) -> dict:
    """The residual (a registry name with run dir, or a factory) and the tuned PID on the typed set and the suite."""
    out = {}
    for suite in (TYPED, suite_for(cfg)):
        name, run = controller
        res = evaluate_suite(cfg, name, suite, seed=EVAL_SEED, controller_run_dir=run)
        pid = evaluate_suite(cfg, "pid", suite, seed=EVAL_SEED, controller_run_dir=gains_dir)
        out[suite] = {"residual": res, "pid": pid}
    return out


def residual_size(cfg, controller) -> float:
    """Mean |residual| (kPa, over muscles and steps) on the typed set's fast sines."""
    name, run = controller
    env = make_env_for(cfg, seed=EVAL_SEED)
    from tracker_lite.envs.tracking import TrackingEnv
    from tracker_lite.run.controllers import build_controller
    from tracker_lite.task.typed import typed_trajectories
    ctrl = build_controller(name, cfg, run_dir=run, env=env) if isinstance(name, str) else name(cfg, env=env)
    lo, hi = (float(v) for v in env.angle_range_deg) if hasattr(env, "angle_range_deg") else (
        cfg.task.angle_min_deg, cfg.task.angle_max_deg)
    sizes = []
    for tr in typed_trajectories(lo, hi)["fast sines"]:
        ctrl.reset()
        tracking = TrackingEnv(env, cfg.task)
        if hasattr(ctrl, "begin_trajectory"):
            ctrl.begin_trajectory(tr)
        obs, info = tracking.reset(seed=EVAL_SEED, options={"trajectory": tr})
        done = False
        while not done:
            cmd = ctrl.act(obs, info["tau"])
            sizes.append(np.abs(ctrl.residual.last_residual_kpa).mean())
            obs, _, _, done, info = tracking.step(cmd)
    return float(np.mean(sizes))


def cell_lines(label: str, ev: dict, size: float) -> tuple[list[str], dict]:
    typed, suite = ev[TYPED], next(v for k, v in ev.items() if k != TYPED)
    rt, pt = typed["residual"]["types"], typed["pid"]["types"]
    ratios = {k: rt[k] / pt[k] for k in TYPES}
    over_typed = typed["residual"]["mean"] / typed["pid"]["mean"]
    over_suite = suite["residual"]["mean"] / suite["pid"]["mean"]
    row = (f"| {label} | " + " | ".join(f"{rt[k]:.3g} / {pt[k]:.3g} (**{ratios[k]:.2f}**)" for k in TYPES)
           + f" | {over_typed:.2f} | {over_suite:.2f} ({suite['residual']['mean']:.3g} / {suite['pid']['mean']:.3g}) "
           f"| {size:.1f} |")
    return [row], {"types": ratios, "typed": over_typed, "suite": over_suite, "residual_kpa_fast": size}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="manip")
    ap.add_argument("--participants", nargs="+", default=["nominal"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--steps", type=int, default=9000)
    ap.add_argument("--at", type=int, nargs="*", default=[], help="also evaluate the checkpoints after these env steps")
    ap.add_argument("--set", dest="sets", action="append", default=[])
    ap.add_argument("--jobs", type=int, default=1, help="training runs at a time (one core each)")
    ap.add_argument("--out", type=Path, default=Path("runs/residual"))
    a = ap.parse_args()
    command = "OPENBLAS_NUM_THREADS=1 python " + " ".join(sys.argv)
    cfgs = {p: make_config(a.preset, {**parse_set(a.sets), "env.participant": p}) for p in a.participants}
    t = next(iter(cfgs.values())).train                     # --at: a checkpoint the run writes and still keeps
    for n in a.at:
        if n % t.checkpoint_every or not 0 < n < a.steps or (a.steps - n) // t.checkpoint_every >= t.keep_checkpoints:
            sys.exit(f"--at {n}: the runs keep checkpoints every train.checkpoint_every={t.checkpoint_every} steps, "
                     f"the last train.keep_checkpoints={t.keep_checkpoints}; choose a multiple within those or "
                     f"--set train.keep_checkpoints={(a.steps - n) // t.checkpoint_every + 1}")
    gains = {p: tuned_gains(c, a.out) for p, c in cfgs.items()}
    jobs, runs = [], {}
    for p in a.participants:
        for s in a.seeds:
            run_dir = a.out / f"{p}-s{s}"
            runs[(p, s)] = run_dir
            if not (run_dir / "summary.json").is_file():
                run_dir.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(gains[p], run_dir / GAINS_FILE)      # the residual's base: the PID tuned for p
                jobs.append((run_dir, train_cmd(run_dir, a.preset, p, s, a.steps, a.sets)))
    run_all(jobs, a.jobs)

    head = ("| run | " + " | ".join(f"{k}: res / PID (ratio)" for k in TYPES)
            + " | typed mean ratio | suite ratio (res / PID) | residual on fast sines [kPa] |")
    lines, cells = [head, "|---|" + "---|" * (len(TYPES) + 3)], {}
    for (p, s), run_dir in runs.items():
        cfg = cfgs[p]
        _, rcfg = policy_from_run(run_dir, cfg)
        sel = select_run(run_dir, cfg, log=lambda m: print(f"{p} s{s} {m}", file=sys.stderr, flush=True))
        versions = [(f"{p} s{s}", ("tracker+pid", run_dir)), (f"{p} s{s} ungated", (ungated_policy(run_dir, cfg), None))]
        versions += [(f"{p} s{s} @{n}", (checkpoint_policy(run_dir, cfg, n), None)) for n in a.at]
        for label, ctrl in versions:
            ev = evaluate_pair(cfg, ctrl, run_dir)               # the PID beside it: the run's own base
            rows, cell = cell_lines(label, ev, residual_size(cfg, ctrl))
            lines += rows
            cells[label] = cell
            if label == f"{p} s{s}":
                cell["selection"] = {k: sel.record[k] for k in ("decision", "evidence_steps", "steps")}
            print(rows[0], flush=True)
    final = {k: v for k, v in cells.items() if "@" not in k and "ungated" not in k}
    ungated = [v for k, v in cells.items() if k.endswith("ungated")]
    worst = {k: max(v["types"].values()) for k, v in final.items()}
    per_run = ", ".join(f"{v['typed']:.2f}" for v in final.values())
    summary = [f"Typed-set mean ratio over the {len(final)} final runs: {np.mean([v['typed'] for v in final.values()]):.2f}"
               f" (per run {per_run}); suite ratio {np.mean([v['suite'] for v in final.values()]):.2f}.",
               f"Runs with every type <= 1.0: {sum(w <= 1.0 for w in worst.values())} of {len(final)}; "
               f"below the PID on the typed mean: {sum(v['typed'] < 1 for v in final.values())} of {len(final)}; "
               f"above 1.2x: {sum(v['typed'] > 1.2 for v in final.values())}.",
               f"Ungated (no selection): typed mean ratio {np.mean([v['typed'] for v in ungated]):.2f}, runs with every "
               f"type <= 1.0: {sum(max(v['types'].values()) <= 1.0 for v in ungated)} of {len(ungated)}.",
               "Selection: " + ", ".join(f"{k} {v['selection']['decision']}" for k, v in final.items()) + ".",
               "Worst type per run: " + ", ".join(f"{k} {max(v['types'], key=v['types'].get)} {worst[k]:.2f}"
                                                  for k, v in final.items()) + "."]
    text = [f"# The residual controller on {a.preset} (MSE deg^2, evaluation seed {EVAL_SEED})", "", *summary, "",
            *lines, "", "PID beside each run: the run's own pid_gains.json, the residual's base (tuned for the "
            "participant when the run was made: " + ", ".join(f"{p} {g}" for p, g in gains.items()) + ")", "",
            f"Command: `{command}`", ""]
    publish(a.out / "residual", text, {"cells": cells, "command": command})


def publish(stem: Path, text: list[str], record: dict) -> None:
    """The report as stem.md, its record as stem.json, and the report on stdout."""
    stem.parent.mkdir(parents=True, exist_ok=True)
    stem.with_suffix(".md").write_text("\n".join(text))
    atomic_write_json(stem.with_suffix(".json"), record)
    print("\n".join(text))


if __name__ == "__main__":
    main()
