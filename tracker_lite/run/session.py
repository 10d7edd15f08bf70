"""A training run's parts, built, resumed, reported and summarised one way for both drivers' callers.

`open_run` makes the run directory's contents (config.json, episodes/, checkpoints/,
metrics.jsonl) and the agent, and on `resume` recovers carefully: temp files a crash left are
removed, a half-written metrics line is cut, the newest readable checkpoint is restored, the
replay is counted (steps collected after that checkpoint count), and metrics records past the
point resumed from are dropped, so metrics.jsonl never repeats a step. The synchronous trainer
(train_loop.py) and the threaded runtime (runtime.py) both start from it, report with
`progress_line` and end with `finish`.
"""
from __future__ import annotations

import json
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import Config, save_config
from ..files import append_jsonl, atomic_write_json, atomic_write_text
from ..model.agent import Agent
from .checkpoints import Checkpoints, Progress
from .controllers import residual_base
from .driver import training_trajectories
from ..task.suites import suite_for
from .evaluate import evaluate_policy
from .policy import SNAPSHOT
from .select import select_run
from .replay import Replay


def default_log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def remove_temp_files(run_dir: Path) -> list[str]:
    """Delete temp files a crash left mid-write (`.<name>.*.tmp`, from tracker_lite.files); return their names."""
    removed = []
    for sub in (run_dir, run_dir / "episodes", run_dir / "checkpoints"):
        for p in sorted(sub.glob(".*.tmp")) if sub.is_dir() else []:
            p.unlink(missing_ok=True)
            removed.append(str(p.relative_to(run_dir)))
    return removed


def repair_jsonl(path: Path) -> bool:
    """Cut a half-written last line (a crash mid-append) off a .jsonl file; True if one was cut."""
    if not path.is_file():
        return False
    data = path.read_bytes()
    if not data or data.endswith(b"\n"):
        return False
    with open(path, "r+b") as f:
        f.truncate(data.rfind(b"\n") + 1)
    return True


def drop_metrics_after(path: Path, step: int) -> int:
    """Remove metrics records logged past env step `step` (their steps are collected again); return how many."""
    if not path.is_file():
        return 0
    keep, dropped = [], 0
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rec_step = json.loads(line).get("step")
        except (json.JSONDecodeError, AttributeError):
            rec_step = None
        if isinstance(rec_step, (int, float)) and rec_step > step:
            dropped += 1
            continue
        keep.append(line)
    if dropped:
        atomic_write_text(path, "".join(f"{line}\n" for line in keep))
    return dropped


def replay_env_steps(replay: Replay) -> int:
    """Env steps held in the replay: rows minus the episodes' first rows (which follow no action)."""
    with replay._lock:
        return int(sum(len(c["obs"]) - int(np.sum(c["is_first"])) for c in replay.chunks))


def episode_rng(seed: int, env_steps: int) -> np.random.Generator:
    """The stream of episode targets, simulator seeds and prefill actions; a resume continues on a new one."""
    return np.random.default_rng([seed, 3] if env_steps == 0 else [seed, 3, env_steps])


class MetricsLog:
    """metrics.jsonl, appended by several threads under one lock; non-finite values are written as null."""

    def __init__(self, path: Path) -> None:
        self.path, self._lock = Path(path), threading.Lock()

    def __call__(self, record: dict) -> None:
        clean = {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in record.items()}
        with self._lock:
            append_jsonl(self.path, clean)


@dataclass
class TrainingRun:
    """Everything a training run is made of, whichever mode drives it."""

    cfg: Config
    run_dir: Path
    log: Callable[[str], None]
    trajs: list
    replay: Replay
    agent: Agent
    ckpts: Checkpoints
    progress: Progress
    metrics: MetricsLog
    eval_limit_steps: int | None = None
    ratio_start_steps: int = 0            # env steps at which the restored update count was reached
    recovered: dict = field(default_factory=dict)
    last_metrics: dict = field(default_factory=dict)
    port: str | None = None               # the rig it trains on: the final evaluation runs there, periodic ones only
                                          # with train.rig_eval_every (learner.RigEvaluations)
    last_eval_measured: str = ""          # where the last evaluation ran (evaluate.measured_where)
    eval_skipped: str | None = None       # why the final evaluation must not run (a rig stopped in a safe state)

    def evaluate(self, out_dir: Path | None = None) -> dict:
        """The policy's mean action on the preset's suite, where it trains: the simulator or the rig (evaluate_policy);
        with `eval_skipped`, nowhere: an evaluate_suite-shaped result without figures that says why."""
        if self.eval_skipped:
            cfg = self.cfg
            return {"suite": suite_for(cfg), "controller": "tracker", "preset": cfg.preset, "env_preset": cfg.env.preset,
                    "participant": cfg.env.participant, "seed": cfg.train.seed, "trajectories": [], "mean": None,
                    "std": None, "measured": f"nowhere: {self.eval_skipped}"}
        return evaluate_policy(self.cfg, self.agent, out_dir, self.cfg.train.seed, self.eval_limit_steps, self.port)


def open_run(cfg: Config, run_dir: Path, n_joints: int, n_muscles: int, resume: bool = False,
             log: Callable[[str], None] = default_log, eval_limit_steps: int | None = None) -> TrainingRun:
    """Make (or, with `resume`, recover) a run directory and the agent that trains in it."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    removed = remove_temp_files(run_dir) if resume else []
    cut = resume and repair_jsonl(run_dir / "metrics.jsonl")
    save_config(cfg, run_dir)
    tc = cfg.train
    trajs = training_trajectories(cfg, tc.seed)
    replay = Replay(run_dir / "episodes", tc.replay_capacity, tc.seed, cfg.finetune.this_fitting_share)
    pid = residual_base(cfg, run_dir, n_joints, n_muscles, log)
    run = TrainingRun(cfg, run_dir, log, trajs, replay, Agent(cfg, trajs, n_joints, n_muscles, seed=tc.seed, pid=pid),
                      Checkpoints(run_dir, tc.keep_checkpoints), Progress(), MetricsLog(run_dir / "metrics.jsonl"),
                      eval_limit_steps)
    if resume:
        _recover(run, removed, cut)
    else:
        for s in replay.skipped:
            log(f"replay: skipped damaged file {s}")
        if replay.chunks:
            log(f"note: {run_dir} already holds {len(replay.chunks)} replay chunks; this fresh run trains on them "
                f"too (use --resume to continue that run, or a new --run-dir)")
    return run


def _recover(run: TrainingRun, removed: list[str], metrics_cut: bool) -> None:
    """Restore the newest checkpoint; count the replay; drop metrics past the resume point; say what was recovered."""
    log = run.log
    restored = run.ckpts.restore_latest(run.agent, log)
    in_replay = replay_env_steps(run.replay)
    rec = {"temp_files_removed": removed, "metrics_line_cut": metrics_cut, "damaged_skipped": list(run.replay.skipped),
           "chunks": len(run.replay.chunks), "replay_rows": run.replay.steps, "replay_env_steps": in_replay,
           "checkpoint_env_steps": None, "updates": 0}
    if restored is not None:
        run.progress = restored
        run.ratio_start_steps = restored.env_steps
        rec.update(checkpoint_env_steps=restored.env_steps, updates=run.agent.updates)
    # steps collected after the last checkpoint are in the replay: they count
    run.progress.env_steps = max(run.progress.env_steps, in_replay)
    rec["metrics_dropped"] = drop_metrics_after(run.metrics.path, run.progress.env_steps)
    run.recovered = rec
    ck = ("no readable checkpoint (starting the learner fresh)" if restored is None else
          f"checkpoint at {rec['checkpoint_env_steps']} env steps, {rec['updates']} updates")
    after = in_replay - (rec["checkpoint_env_steps"] or 0)
    after = (f"{after} after that checkpoint" if after >= 0 else
             f"{-after} steps the checkpoint counted were still in the collector's unfinished chunk and are lost")
    log(f"recovered: {ck}; replay {rec['chunks']} complete chunks, {in_replay} env steps ({after}); "
        f"{len(removed)} leftover temp file(s) removed; {len(rec['damaged_skipped'])} damaged file(s) skipped")
    for name in removed:
        log(f"  removed half-written {name}")
    for s in rec["damaged_skipped"]:
        log(f"  skipped damaged {s}")
    if metrics_cut:
        log("  cut the half-written last line of metrics.jsonl")
    if rec["metrics_dropped"]:
        log(f"  dropped {rec['metrics_dropped']} metrics record(s) past env step {run.progress.env_steps}")
    log(f"resumed at {run.progress.env_steps} env steps, {run.agent.updates} updates")


ETA_MAX_S = 30 * 86400.0         # an ETA beyond a month means the run is not moving: shown as --


def progress_line(run: TrainingRun, steps: int, updates: int, sps: float, eta_s: float, extra: str = "") -> str:
    """One progress line: where the run is, the learner's losses (or that it is still in prefill), the last eval."""
    m, p = run.last_metrics, run.progress
    if m:
        learning = (f"wm {m.get('wm/loss', float('nan')):.3f}  actor {m.get('actor/loss', float('nan')):.3f}  "
                    f"critic {m.get('critic/loss', float('nan')):.3f}")
    elif updates > 0:                   # resumed: the next update waits for env steps collected from here on
        learning = f"resumed at {run.ratio_start_steps} env steps, no update since yet"
    elif steps < run.cfg.train.prefill_steps:
        learning = "prefill (no updates yet)"
    else:
        learning = "prefill done, no update yet"
    where = run.last_eval_measured or "on the simulator"
    ev = "" if not np.isfinite(p.last_eval_mse) else f"  last eval MSE {p.last_eval_mse:.1f} ({where})"
    known = sps > 0 and np.isfinite(eta_s) and eta_s < ETA_MAX_S     # no steps lately: no honest estimate
    eta = f"{max(eta_s, 0.0) / 60:.1f} min" if known else "--"
    return (f"step {steps}/{run.cfg.train.steps}  {sps:.1f} env steps/s  updates {updates}  {learning}{ev}"
            f"{extra}  ETA {eta}")


def evaluate_now(run: TrainingRun, steps: int) -> dict:
    """The periodic evaluation on the simulator: metrics record, progress counter and a log line."""
    return record_eval(run, steps, run.evaluate())


def record_eval(run: TrainingRun, steps: int, res: dict, extra: dict | None = None, policy: str | None = None) -> dict:
    """A periodic evaluation's metrics record, progress counter and log line, naming where it was measured and (`policy`)
    which policy it measured when that is not the learner's current one."""
    mean = res["mean"]
    run.progress.last_eval_mse = float("nan") if mean is None else mean
    run.last_eval_measured = res["measured"]
    run.metrics({"step": steps, "wall_time": time.time(), "updates": run.agent.updates,
                 "eval/mse_mean": mean, "eval/mse_std": res["std"], "eval/on_rig": float(run.port is not None),
                 **(extra or {})})
    figure = "no complete trajectory" if mean is None else f"MSE {mean:.1f} +/- {res['std']:.1f} deg^2"
    cut = ("" if not res.get("stopped_by") else f"; stopped by {res['stopped_by']} after "
           f"{res['trajectories_completed']} of {res['trajectories_planned']} trajectories, the mean covers those")
    run.log(f"eval at {steps} env steps, {policy or f'{run.agent.updates} updates'}: {figure} ({res['suite']} suite, "
            f"measured {res['measured']}{cut})")
    return res


def jsonable(obj):
    if isinstance(obj, dict):
        return {k: jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def finish(run: TrainingRun, t_start: float, extra: dict | None = None) -> dict:
    """The final evaluation (logs and plots in run_dir/eval-<suite>/), summary.json and the last metrics record.

    A residual (tracker+pid) is first given its evidence, where real episodes saw it beat its PID (run/select.py), so
    that the final figure is the deployed controller's."""
    selection = None
    if run.agent.pid is not None and not run.eval_skipped and (run.run_dir / SNAPSHOT).is_file():
        sel = select_run(run.run_dir, run.cfg, run.port, log=run.log, limit_steps=run.eval_limit_steps)
        run.agent.evidence, selection = sel.evidence, sel.record
    res = run.evaluate(run.run_dir)
    steps = run.progress.env_steps
    summary = {"run_dir": str(run.run_dir), "env_steps": steps, "updates": run.agent.updates,
               "wall_s": time.monotonic() - t_start, "eval_mse_mean": res["mean"], "eval_mse_std": res["std"],
               "eval": res, **(extra or {})}
    if selection is not None:
        summary["selection"] = selection
    if run.recovered:
        summary["recovered"] = run.recovered
    run.metrics({"step": steps, "wall_time": time.time(), "eval/mse_mean": res["mean"], "eval/mse_std": res["std"],
                 "eval/on_rig": float(run.port is not None and not run.eval_skipped), "final": True})
    atomic_write_json(run.run_dir / "summary.json", jsonable(summary))
    return summary
