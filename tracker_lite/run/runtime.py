"""The threaded runtime: a collector and a learner side by side, one stop event, clean shutdown.

    main thread   builds everything, reports progress every train.report_every_s, stops on the
                  step budget, --minutes, Ctrl-C or SIGTERM
    collector     drives the device at its clock (tracker_lite.run.collector)
    learner       trains and publishes snapshots (tracker_lite.run.learner)
    replay-writer writes completed chunks (atomic .npz) off the control thread

Shutdown: the stop event is set; the collector vents first, then flushes its partial chunk;
the writer drains; the learner finishes its update; a final checkpoint and snapshot are saved;
the env is closed (vents again). Resume (`resume=True`) removes leftover temp files, loads every
complete chunk, restores the newest readable checkpoint and says what it recovered.
"""
from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import Config, save_config
from ..envs import factory
from ..envs.safety import SafetyWrapper, sigterm_as_interrupt
from ..envs.tracking import TrackingEnv
from ..files import append_jsonl, atomic_write_json
from ..model.agent import Agent
from .collector import BackgroundWriter, Collector, Handoff, PacedEnv, Shared, timing_summary
from .learner import Learner
from .policy import SNAPSHOT, save_snapshot
from .replay import ChunkWriter, Replay
from .train_loop import Checkpoints, Progress, evaluate_policy, training_trajectories


class ThreadFailed(RuntimeError):
    """The collector or learner thread raised; the run was stopped, vented and checkpointed."""


def _default_log(msg: str) -> None:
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


def _innermost_with(env, attr: str):
    """The wrapped env (following `.env`) that itself holds `attr`, else the innermost one."""
    while attr not in vars(env) and "env" in vars(env):
        env = vars(env)["env"]
    return env


def replay_env_steps(replay: Replay) -> int:
    """Env steps held in the replay: rows minus the episodes' first rows (which follow no action)."""
    with replay._lock:
        return int(sum(len(c["obs"]) - int(np.sum(c["is_first"])) for c in replay.chunks))


class MetricsLog:
    """metrics.jsonl, appended by several threads under one lock."""

    def __init__(self, path: Path) -> None:
        self.path, self._lock = Path(path), threading.Lock()

    def __call__(self, record: dict) -> None:
        with self._lock:
            append_jsonl(self.path, record)


class Runtime:
    """One threaded training run; `run()` returns the same summary dict as the synchronous `train()`."""

    def __init__(self, cfg: Config, run_dir: Path, resume: bool = False, port: str | None = None,
                 minutes: float | None = None, log: Callable[[str], None] = _default_log, speed: float = 1.0,
                 eval_limit_steps: int | None = None) -> None:
        self.cfg, self.run_dir, self.resume, self.port = cfg, Path(run_dir), resume, port
        self.minutes, self.log, self.speed, self.eval_limit_steps = minutes, log, speed, eval_limit_steps
        self.shared, self.handoff = Shared(), Handoff()
        self.recovered: dict = {}

    # ------------------------------------------------------------------ building
    def _build(self) -> None:
        cfg, tc, log = self.cfg, self.cfg.train, self.log
        self.run_dir.mkdir(parents=True, exist_ok=True)
        removed = remove_temp_files(self.run_dir) if self.resume else []
        cut = self.resume and repair_jsonl(self.run_dir / "metrics.jsonl")
        save_config(cfg, self.run_dir)
        self.trajs = training_trajectories(cfg, tc.seed)
        base = factory.make_env_for(cfg, port=self.port, seed=tc.seed)
        if self.port is None:                  # the simulator, paced at its device clock, under the supervisor
            self.device = PacedEnv(base, self.speed)
            self.safety = SafetyWrapper(self.device, log=log)
        else:                                  # the rig: make_env_for already wraps it in the supervisor
            self.safety = base if isinstance(base, SafetyWrapper) else SafetyWrapper(base, log=log)
            self.device = _innermost_with(self.safety, "latencies_s")
        self.tracking = TrackingEnv(self.safety, cfg.task)
        n, m = int(self.safety.n_joints), int(self.safety.n_muscles)
        self.replay = Replay(self.run_dir / "episodes", tc.replay_capacity, tc.seed, tc.recent_fraction)
        self.agent = Agent(cfg, self.trajs, n, m, seed=tc.seed)
        self.template = Agent(cfg, None, n, m, seed=tc.seed)
        self.ckpts = Checkpoints(self.run_dir, tc.keep_checkpoints)
        self.progress = Progress()
        if self.resume:
            self._recover(removed, cut)
        elif self.replay.chunks:
            log(f"note: {self.run_dir} already holds {len(self.replay.chunks)} replay chunks; this fresh run "
                f"trains on them too (use --resume to continue that run, or a new --run-dir)")
        self.shared.env_steps, self.shared.episodes = self.progress.env_steps, self.progress.episodes
        self.shared.updates = self.agent.updates
        self.metrics = MetricsLog(self.run_dir / "metrics.jsonl")
        self.writer = BackgroundWriter(self.replay, log)
        self.chunks = ChunkWriter(self.writer, tc.chunk_len)
        rng = np.random.default_rng([tc.seed, 3, self.progress.env_steps])
        self.collector = Collector(cfg, self.tracking, self.safety, self.shared, self.handoff, self.chunks,
                                   self.trajs, rng, log, auto_rearm=self.port is None)
        self.learner = Learner(cfg, self.agent, self.template, self.replay, self.shared, self.handoff, self.ckpts,
                               self.progress, self.run_dir, self.metrics, log, self.eval_limit_steps,
                               ratio_start_steps=self.recovered.get("checkpoint_env_steps") or 0)   # updates counted there

    def _recover(self, removed: list[str], metrics_cut: bool) -> None:
        """Restore the newest checkpoint; count the replay; say what was recovered."""
        log = self.log
        restored = self.ckpts.restore_latest(self.agent, log)
        in_replay = replay_env_steps(self.replay)
        rec = {"temp_files_removed": removed, "metrics_line_cut": metrics_cut, "damaged_skipped": list(self.replay.skipped),
               "chunks": len(self.replay.chunks), "replay_rows": self.replay.steps, "replay_env_steps": in_replay,
               "checkpoint_env_steps": None, "updates": 0}
        if restored is not None:
            self.progress = restored
            rec.update(checkpoint_env_steps=restored.env_steps, updates=self.agent.updates)
        # steps collected after the last checkpoint are in the replay: they count
        self.progress.env_steps = max(self.progress.env_steps, in_replay)
        self.recovered = rec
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
        log(f"resumed at {self.progress.env_steps} env steps, {self.agent.updates} updates")

    # ------------------------------------------------------------------ running
    def run(self) -> dict:
        """Run until the step budget, --minutes, Ctrl-C or SIGTERM; then shut down, evaluate, summarise."""
        old_switch = sys.getswitchinterval()
        old_term = signal.getsignal(signal.SIGTERM) if threading.current_thread() is threading.main_thread() else None
        self._build()
        sh, tc = self.shared, self.cfg.train
        t_start, steps_start = time.monotonic(), sh.env_steps
        deadline = None if self.minutes is None else t_start + 60.0 * self.minutes
        self.log(f"threaded runtime: {'rig on ' + self.port if self.port else f'simulator at {self.speed:g}x real time'}, "
                 f"period {self.cfg.env.control_period_s * 1000:.0f} ms, train ratio cap {tc.train_ratio:g}"
                 f" floor {tc.ratio_floor:g}, switch interval {tc.switch_interval_s * 1000:g} ms")
        interrupted = None
        sigterm_as_interrupt()
        sys.setswitchinterval(tc.switch_interval_s)
        try:
            self.learner.start()
            self.collector.start()
            last_report, mark = time.monotonic(), 0
            while not sh.stop.wait(0.05):
                now = time.monotonic()
                if deadline is not None and now >= deadline:
                    sh.stop.set()
                if now - last_report >= tc.report_every_s:
                    mark = self._report(t_start, steps_start, mark)
                    last_report = now
        except KeyboardInterrupt as e:
            interrupted = e
            self.log("interrupted: venting, saving what was collected and a checkpoint")
        finally:
            sh.stop.set()
            self._shutdown()
            sys.setswitchinterval(old_switch)
            if old_term is not None:
                signal.signal(signal.SIGTERM, old_term)
        self._report(t_start, steps_start, 0)
        if sh.errors:
            name, err = sh.errors[0]
            raise ThreadFailed(f"the {name} thread failed: {err!r}; data and a checkpoint are in {self.run_dir}") from err
        if interrupted is not None:
            raise interrupted
        return self._finish(t_start)

    def _shutdown(self) -> None:
        """Collector vents and flushes, writer drains, learner stops, final checkpoint, env closed."""
        for t in (self.collector, self.learner):
            if t.is_alive():
                t.join()
        self.writer.close()
        self.shared.events.append("writer_closed")
        self.ckpts.save(self.agent, self.learner.progress_now())     # also with 0 updates: resume keeps the counters
        self.shared.events.append("checkpoint")
        if self.agent.updates > 0:
            save_snapshot(self.agent, self.run_dir / SNAPSHOT, self.agent.updates, self.shared.env_steps)
        self.tracking.close()                  # SafetyWrapper.close vents again, then closes the device

    def _period(self) -> float:
        """The device's period in wall seconds (the paced simulator's is shortened by its speed)."""
        return float(getattr(self.device, "wall_period_s", getattr(self.device, "period_s", self.cfg.env.control_period_s)))

    def timing(self) -> dict:
        """Observation-to-command latency summary of the whole run (ms) and missed periods."""
        return timing_summary(list(getattr(self.device, "latencies_s", [])), self._period())

    def _report(self, t_start: float, steps_start: int, mark: int) -> int:
        """One metrics.jsonl record and one progress line; returns the latency index reached."""
        sh, tc = self.shared, self.cfg.train
        updates = sh.updates                   # read before env_steps: steps only grow, so the ratio is not overstated
        steps = sh.env_steps
        lat = list(getattr(self.device, "latencies_s", []))
        period = self._period()
        recent, overall = timing_summary(lat[mark:], period), timing_summary(lat, period)
        elapsed = time.monotonic() - t_start
        after_prefill = max(0, steps - tc.prefill_steps)
        ratio = updates / after_prefill if after_prefill else float("nan")
        age = time.monotonic() - sh.policy_published_at if sh.policy_version >= 0 else float("nan")
        rec = {"step": steps, "wall_time": time.time(), "updates": updates, "fps": (steps - steps_start) / max(elapsed, 1e-9),
               "train/ratio": ratio, "train/ratio_cap": tc.train_ratio, "train/learner_busy": self.learner.busy_fraction(),
               "policy/version": sh.policy_version, "policy/age_s": age, "policy/swaps": sh.swaps,
               "control/latency_p50_ms": recent["median_ms"], "control/latency_p99_ms": recent["p99_ms"],
               "control/latency_max_ms": recent["max_ms"], "control/missed": overall["missed"],
               "control/steps": overall["n"], "replay/steps": self.replay.steps, "replay/chunks_written": self.writer.chunks,
               "collector/floor_wait_s": sh.floor_waits_s, "collector/safe_states": sh.safe_states}
        rec.update({k: float(v) for k, v in self.learner.last_metrics.items()})
        self.metrics({k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in rec.items()})
        self.log(f"step {steps}/{tc.steps}  updates {updates}  ratio {ratio:.3f} (cap {tc.train_ratio:g})  "
                 f"snapshot v{sh.policy_version} age {age:.1f} s  latency p50/p99/max "
                 f"{recent['median_ms']:.2f}/{recent['p99_ms']:.2f}/{recent['max_ms']:.2f} ms  missed {overall['missed']}  "
                 f"replay {self.replay.steps} steps  wm {self.learner.last_metrics.get('wm/loss', float('nan')):.3f}")
        return len(lat)

    def _finish(self, t_start: float) -> dict:
        sh, tc = self.shared, self.cfg.train
        res = evaluate_policy(self.cfg, self.agent, self.run_dir, tc.seed, self.eval_limit_steps)
        after_prefill = max(0, sh.env_steps - tc.prefill_steps)
        summary = {"run_dir": str(self.run_dir), "env_steps": sh.env_steps, "updates": self.agent.updates,
                   "wall_s": time.monotonic() - t_start, "eval_mse_mean": res["mean"], "eval_mse_std": res["std"],
                   "eval": res, "runtime": "threaded", "timing": self.timing(),
                   "ratio_reached": self.agent.updates / after_prefill if after_prefill else None,
                   "learner_busy": self.learner.busy_fraction(), "snapshots_published": self.handoff.published, "snapshot_swaps": sh.swaps,
                   "chunks_written": self.writer.chunks, "safety": dict(self.safety.counters),
                   "recovered": self.recovered}
        self.metrics({"step": sh.env_steps, "wall_time": time.time(), "eval/mse_mean": res["mean"],
                      "eval/mse_std": res["std"], "final": True})
        atomic_write_json(self.run_dir / "summary.json", _jsonable(summary))
        return summary


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def train_threaded(cfg: Config, run_dir: Path, resume: bool = False, port: str | None = None,
                   minutes: float | None = None, log: Callable[[str], None] = _default_log, speed: float = 1.0,
                   eval_limit_steps: int | None = None) -> dict:
    """Train with the threaded collector/learner runtime (the rig, or the simulator paced at `speed`x)."""
    return Runtime(cfg, run_dir, resume, port, minutes, log, speed, eval_limit_steps).run()
