"""The real-time runtime: a collector in this process, the learner in its own, one stop, clean shutdown.

    main thread   builds everything, shares the counters with the learner process, reports
                  progress every train.report_every_s, stops on the step budget, --minutes,
                  Ctrl-C, SIGTERM or a learner process that died
    collector     drives the device at its clock (tracker_lite.run.collector)
    replay-writer writes completed chunks (atomic .npz) off the control thread
    watcher       hands each new snapshot.npz to the collector (tracker_lite.run.learner_proc)
    learner       its own process (learner_proc.learner_main): reads the replay from the run
                  directory, trains, writes checkpoints and snapshot.npz

Shutdown: the stop event is set; the collector vents first, then flushes its partial chunk;
the writer drains; the learner finishes its update and saves a final checkpoint and snapshot at the
collector's final counters; the env is closed (vents again). Resume (`resume=True`) removes leftover
temp files, loads every complete chunk, restores the newest readable checkpoint and says what it
recovered; the learner process restores the same checkpoint.
"""
from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path
from typing import Callable


from ..config import Config
from ..hw import factory
from ..envs.safety import SafetyWrapper, sigterm_as_interrupt
from ..envs.tracking import TrackingEnv
from ..model.pace import GATE
from .budget import measure_update_s, ratio_note
from .collector import BackgroundWriter, Collector, Handoff, PacedEnv, Shared, timing_summary
from .learner import RigEvaluations
from .learner_proc import LearnerDied, LearnerProcess, SnapshotWatcher, helper_priority
from .policy import SNAPSHOT
from .replay import ChunkWriter
from .session import default_log, episode_rng, finish, open_run, progress_line


# The snapshot watcher, the one thread of this interpreter besides the writer that does real work,
# starts a load only while the pace gate (model/pace.py) is open: not from GATE_LEAD_S before each
# observation until the command has left (GATE_HOLD_S after the observation at most). Simulator only:
# the rig's observation time is the device's. The learner is in its own process and needs no gate.
GATE_LEAD_S = 0.004
GATE_HOLD_S = 0.010


class ThreadFailed(RuntimeError):
    """The collector thread raised or the learner process died; the run was stopped and vented, its data kept."""


def _innermost_with(env, attr: str):
    """The wrapped env (following `.env`) that itself holds `attr`, else the innermost one."""
    while attr not in vars(env) and "env" in vars(env):
        env = vars(env)["env"]
    return env


class Runtime:
    """One threaded training run; `run()` returns the same summary dict as the synchronous `train()`."""

    def __init__(self, cfg: Config, run_dir: Path, resume: bool = False, port: str | None = None,
                 minutes: float | None = None, log: Callable[[str], None] = default_log, speed: float = 1.0,
                 eval_limit_steps: int | None = None) -> None:
        self.cfg, self.run_dir, self.resume, self.port = cfg, Path(run_dir), resume, port
        self.minutes, self.log, self.speed, self.eval_limit_steps = minutes, log, speed, eval_limit_steps
        self.shared, self.handoff = Shared(), Handoff()

    # ------------------------------------------------------------------ building
    def _build(self) -> None:
        cfg, tc, log = self.cfg, self.cfg.train, self.log
        base = factory.make_env_for(cfg, port=self.port, seed=tc.seed)
        if self.port is None:                  # the simulator, paced at its device clock, under the supervisor
            self.device = PacedEnv(base, self.speed, GATE, GATE_LEAD_S, GATE_HOLD_S)
            self.safety = SafetyWrapper(self.device, log=log)
        else:                                  # the rig: make_env_for already wraps it in the supervisor
            self.safety = base if isinstance(base, SafetyWrapper) else SafetyWrapper(base, log=log)
            self.device = _innermost_with(self.safety, "latencies_s")
        self.tracking = TrackingEnv(self.safety, cfg.task)
        self.run_ = open_run(cfg, self.run_dir, int(self.safety.n_joints), int(self.safety.n_muscles),
                             self.resume, log, self.eval_limit_steps)
        self.run_.port = self.port             # evaluate where it trains (session.TrainingRun.evaluate)
        self.agent, self.replay, progress = self.run_.agent, self.run_.replay, self.run_.progress
        self.shared.env_steps, self.shared.episodes = progress.env_steps, progress.episodes
        self.shared.updates = self.agent.updates
        self.shared.ratio_start_steps, self.shared.ratio_start_updates = self.run_.ratio_start_steps, self.agent.updates
        self.writer = BackgroundWriter(self.replay, log)
        self.chunks = ChunkWriter(self.writer, tc.chunk_len)
        sh = self.shared
        rig_evals = (RigEvaluations(self.run_, self.safety, lambda: sh.env_steps, sh.stop.is_set)
                     if self.port is not None and tc.rig_eval_every > 0 else None)
        self.collector = Collector(cfg, self.tracking, self.safety, self.shared, self.handoff, self.chunks,
                                   self.run_.trajs, episode_rng(tc.seed, progress.env_steps), log,
                                   auto_rearm=self.port is None, between_episodes=rig_evals)
        nj, nm = int(self.safety.n_joints), int(self.safety.n_muscles)
        self.learner = LearnerProcess(self.run_, nj, nm, log)
        self.watcher = SnapshotWatcher(cfg, self.run_dir / SNAPSHOT, self.handoff, nj, nm, sh.stop, log, GATE,
                                       take_existing=self.agent.updates > 0)

    @property
    def recovered(self) -> dict:
        return self.run_.recovered

    # ------------------------------------------------------------------ running
    def run(self) -> dict:
        """Run until the step budget, --minutes, Ctrl-C or SIGTERM; then shut down, evaluate, summarise."""
        old_switch = sys.getswitchinterval()
        old_term = signal.getsignal(signal.SIGTERM) if threading.current_thread() is threading.main_thread() else None
        self._build()
        self.learner.start()
        sh, tc = self.shared, self.cfg.train
        t_start, steps_start = time.monotonic(), sh.env_steps
        t_collect = t_start
        self.log(f"real-time runtime, the learner in its own process: {'rig on ' + self.port if self.port else f'simulator at {self.speed:g}x real time'}, "
                 f"period {self.cfg.env.control_period_s * 1000:.0f} ms, train ratio cap {tc.train_ratio:g}"
                 f" floor {tc.ratio_floor:g}, switch interval {tc.switch_interval_s * 1000:g} ms")
        interrupted = None
        sigterm_as_interrupt()
        sys.setswitchinterval(tc.switch_interval_s)
        GATE.bind(self.watcher)
        try:
            died = self.learner.wait_ready()
            if died is not None:
                self.log(f"{died}: the run does not start")
                sh.errors.append(("learner", died))
                sh.stop.set()
            else:                              # timed with the learner idle (waiting for data), as it will run
                note = ratio_note(measure_update_s(self.agent), self.cfg, self.speed if self.port is None else 1.0)
                if note:
                    self.log(note)
                self.watcher.start()
                self.collector.start()
                if tc.rt_priority > 0:         # the watcher lifts itself; see learner_proc.helper_priority
                    helper_priority(self._helpers(), True)
            t_collect = time.monotonic()       # rates and --minutes count collection, not the learner's start-up
            deadline = None if self.minutes is None else t_collect + 60.0 * self.minutes
            last_report, mark = time.monotonic(), 0
            while not sh.stop.wait(0.05):
                self._share()
                now = time.monotonic()
                if deadline is not None and now >= deadline:
                    sh.stop.set()
                if now - last_report >= tc.report_every_s:
                    mark = self._report(t_collect, steps_start, mark)
                    last_report = now
        except KeyboardInterrupt as e:
            interrupted = e
            self.log("interrupted: venting, saving what was collected and a checkpoint")
        finally:
            sh.stop.set()
            GATE.open()
            try:
                self._shutdown()
            finally:
                helper_priority(self._helpers(), False)
            GATE.bind(None)
            sys.setswitchinterval(old_switch)
            if old_term is not None:
                signal.signal(signal.SIGTERM, old_term)
        self._report(t_collect, steps_start, 0)
        if sh.errors:
            name, err = sh.errors[0]
            what = f"{err}" if name == "learner" else f"the {name} thread failed: {err!r}"
            raise ThreadFailed(f"{what}; data and a checkpoint are in {self.run_dir}") from err
        if interrupted is not None:
            raise interrupted
        return self._finish(t_start)

    def _helpers(self) -> list:
        """Native ids of the threads besides the collector and the watcher that share its interpreter."""
        return [threading.get_native_id(), getattr(getattr(self.writer, "_thread", None), "native_id", None)]

    def _share(self) -> None:
        """Counters both ways, the learner's lines and figures; a learner process that died stops the run."""
        sh, learner = self.shared, self.learner
        sh.updates = learner.share(sh.env_steps, sh.episodes)
        learner.drain()
        figures = dict(learner.figures)
        if figures:
            self.run_.progress.last_eval_mse = figures.pop("last_eval_mse", float("nan"))
            self.run_.last_metrics = figures
        died = learner.died() if not sh.stop.is_set() else None
        if died is not None:
            self.log(f"{died}: stopping the run; the collector vents and keeps what it collected "
                     f"(resume with --resume from the last checkpoint)")
            sh.errors.append(("learner", died))
            sh.stop.set()

    def _shutdown(self) -> None:
        """Collector vents and flushes, writer drains, learner checkpoints at the final counters and ends, env closed."""
        sh = self.shared
        try:
            for t in (self.collector, self.watcher):
                if t.is_alive():
                    t.join()
            self.writer.close()
            sh.events.append("writer_closed")
            progress = self.run_.progress
            progress.env_steps, progress.episodes = sh.env_steps, sh.episodes
            if self.learner.pid is not None and self.learner.finish(sh.env_steps, sh.episodes):
                sh.events.append("checkpoint")
                sh.updates = int(self.learner.counters["updates"])
            elif self.learner.pid is not None and not sh.errors:   # it ended at the stop, before its checkpoint
                err = self.learner.error.strip().splitlines()[-1] if self.learner.error else "no reason given"
                sh.errors.append(("learner", LearnerDied(f"the learner process ended without its final checkpoint "
                                                         f"({err}); --resume continues from the newest one")))
            restored = self.run_.ckpts.restore_latest(self.agent, self.log)   # the learner's state, for the final eval
            if restored is not None:
                progress.last_eval_mse = restored.last_eval_mse
        finally:
            self.tracking.close()              # SafetyWrapper.close vents again, then closes the device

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
        sps = (steps - steps_start) / max(elapsed, 1e-9)
        after_prefill = max(0, steps - tc.prefill_steps)
        ratio = updates / after_prefill if after_prefill else float("nan")
        age = time.monotonic() - sh.policy_published_at if sh.policy_version >= 0 else float("nan")
        rec = {"step": steps, "wall_time": time.time(), "updates": updates, "fps": sps,
               "train/ratio": ratio, "train/ratio_cap": tc.train_ratio, "train/learner_busy": self.learner.busy_fraction(),
               "policy/version": sh.policy_version, "policy/age_s": age, "policy/swaps": sh.swaps,
               "control/latency_p50_ms": recent["median_ms"], "control/latency_p99_ms": recent["p99_ms"],
               "control/latency_max_ms": recent["max_ms"], "control/missed": overall["missed"],
               "control/steps": overall["n"], "replay/steps": self.replay.steps, "replay/chunks_written": self.writer.chunks,
               "collector/floor_wait_s": sh.floor_waits_s, "collector/safe_states": sh.safe_states,
               "safety/rom_gated": self.safety.counters.get("rom_gated", 0)}     # range-gate interventions so far
        rec.update({k: float(v) for k, v in self.run_.last_metrics.items()})
        self.run_.metrics(rec)
        extra = (f"  ratio {ratio:.3f} (cap {tc.train_ratio:g})  snapshot v{sh.policy_version}"
                 + ("" if age != age else f" age {age:.1f} s")
                 + f"  latency p50/p99/max {recent['median_ms']:.2f}/{recent['p99_ms']:.2f}/{recent['max_ms']:.2f} ms"
                 f"  missed {overall['missed']}")
        eta = (tc.steps - steps) / max(sps, 1e-9)
        self.log(progress_line(self.run_, steps, updates, sps, eta, extra))
        return len(lat)

    def _finish(self, t_start: float) -> dict:
        sh, tc = self.shared, self.cfg.train
        self.run_.progress.env_steps = sh.env_steps
        stop = {}
        if self.port is not None and sh.stopped_by:   # opening the rig again to evaluate would re-arm it
            self.run_.eval_skipped = (f"the rig stopped in a safe state ({sh.stopped_by}) and re-arming it needs the "
                                      "operator, so the final evaluation did not run")
            stop = {"stopped_by": sh.stopped_by, "steps_completed": sh.env_steps, "steps_planned": tc.steps}
        after_prefill = max(0, sh.env_steps - tc.prefill_steps)
        return finish(self.run_, t_start, {
            "runtime": "threaded", "timing": self.timing(),
            "ratio_reached": self.agent.updates / after_prefill if after_prefill else None,
            "learner_busy": self.learner.busy_fraction(),
            "learner_update_ms": self.learner.counters["run_update_ms"] or None,   # median over the run, in its process
            "learner_update_cpu_ms": self.learner.counters["run_update_cpu_ms"] or None,
            "snapshots_published": self.handoff.published,
            "snapshot_swaps": sh.swaps, "chunks_written": self.writer.chunks, "safety": dict(self.safety.counters),
            **stop})


def train_threaded(cfg: Config, run_dir: Path, resume: bool = False, port: str | None = None,
                   minutes: float | None = None, log: Callable[[str], None] = default_log, speed: float = 1.0,
                   eval_limit_steps: int | None = None) -> dict:
    """Train with the threaded collector/learner runtime (the rig, or the simulator paced at `speed`x)."""
    return Runtime(cfg, run_dir, resume, port, minutes, log, speed, eval_limit_steps).run()
