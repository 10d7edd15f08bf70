"""The learner in its own process: the control loop's interpreter never waits on it.

    collector process (the runtime)               learner process (`learner_main`)
      collector thread: device, episode driver      LearnerCore: pretrain, updates, periodic eval,
      replay-writer thread: chunk files (atomic)      checkpoints, snapshot.npz (atomic)
      snapshot watcher: loads snapshot.npz when     DiskReplay: picks up each new chunk file of
        its version changes, hands it over            episodes/ (complete files only: written temp-
      main thread: copies counters both ways,         then-rename)
        reports, notices a learner that died

They share the run directory and a few counters (`Counters`, shared memory with one writer per
slot): env steps and episodes from the collector, updates and the learner's figures back. A second
core does the learning; the control thread shares its interpreter only with the writer, the
watcher (one snapshot load per train.snapshot_every_s, at the pace gate's open time) and the main
thread.

Crash safety is the files': every chunk, checkpoint and snapshot is written temp-then-rename, so a
kill -9 of either process loses no completed file. A learner that dies is noticed by the main thread
within 50 ms: the run stops, the collector vents and flushes its chunk, and the runtime says so. A
collector that dies (its process killed) is noticed by the learner at its next loop: it saves a
checkpoint at the counters it last saw and exits.
"""
from __future__ import annotations

import math
import multiprocessing as mp
import os
import queue
import signal
import statistics
import threading
import time
import traceback
from pathlib import Path
from typing import Callable

from ..config import Config, from_dict, to_dict
from ..files import DamagedFileError
from ..model.acting import ActingPolicy
from ..model.agent import Agent
from .checkpoints import Checkpoints, Progress
from .collector import Handoff
from .driver import training_trajectories
from .learner import LearnerCore
from .policy import SNAPSHOT, load_snapshot, pid_from_record, pid_record, save_snapshot
from .replay import Replay
from .schedules import Clock
from .session import MetricsLog, TrainingRun

SLOTS = ("env_steps", "episodes", "updates", "busy", "update_ms", "run_update_ms", "run_update_cpu_ms", "ready",
         "final", "saved")
REFRESH_S = 0.2                 # how often the learner looks for new chunk files
WATCH_S = 0.05                  # how often the watcher looks at snapshot.npz's version
FIGURES_EVERY_S = 0.5           # how often the learner sends its losses to the runtime's progress line
FINAL_WAIT_S = 60.0             # how long the learner waits for the collector's final counters at the end


class LearnerDied(RuntimeError):
    """The learner process ended while the run was going on."""


class Counters:
    """Shared-memory counters, one writer per slot (SLOTS); float64, so every count below 2**53 is exact."""

    def __init__(self, ctx) -> None:
        self._a = ctx.RawArray("d", len(SLOTS))

    def __getitem__(self, name: str) -> float:
        return self._a[SLOTS.index(name)]

    def __setitem__(self, name: str, value: float) -> None:
        self._a[SLOTS.index(name)] = float(value)


class DiskReplay(Replay):
    """A Replay that also takes in the chunk files another process adds to its directory (`refresh`)."""

    def _load_existing(self) -> None:
        self._seen: set[str] = set()
        self.refresh()

    def refresh(self) -> int:
        """Load every chunk file not seen yet; return how many steps came in. Damaged files are skipped and named."""
        new = [p for p in sorted(self.directory.glob("*.npz")) if p.name not in self._seen]
        self._seen.update(p.name for p in new)
        return self._load_files(new)


# ----------------------------------------------------------------------------- the learner process

def learner_main(spec: dict, counters: Counters, stop, messages) -> None:
    """The learner process: train from the run directory's replay until `stop`, then checkpoint and exit.

    `spec`: run_dir, config (dict), n_joints, n_muscles, port, restore (a checkpoint to restore), pid
    (tracker+pid: the residual's base as policy.pid_record, else None), progress (env_steps, episodes, last_eval_mse), ratio_start_steps, eval_limit_steps, parent (pid).
    `messages` carries ("log", text), ("figures", dict) and ("error", text) to the runtime.
    """
    for sig in (signal.SIGINT, signal.SIGTERM):   # Ctrl-C and systemd's stop reach the whole group: the runtime
        signal.signal(sig, signal.SIG_IGN)       # stops this process itself, after the collector has vented
    log = lambda msg: messages.put(("log", msg))  # noqa: E731
    try:
        run = _open(spec, log)
        counters["ready"] = 1
        _train(run, spec, counters, stop, messages)
    except BaseException:  # noqa: BLE001 - sent to the runtime, which vents and says so
        messages.put(("error", traceback.format_exc()))
        raise SystemExit(1)


def _open(spec: dict, log: Callable[[str], None]) -> TrainingRun:
    """This process's view of the run the runtime opened: same config, agent state and counters, its own replay."""
    cfg = from_dict(spec["config"])
    run_dir, tc = Path(spec["run_dir"]), cfg.train
    trajs = training_trajectories(cfg, tc.seed)
    replay = DiskReplay(run_dir / "episodes", tc.replay_capacity, tc.seed, cfg.finetune.this_fitting_share)
    nj, nm = spec["n_joints"], spec["n_muscles"]
    pid = None if spec["pid"] is None else pid_from_record(spec["pid"], nj, nm)
    agent = Agent(cfg, trajs, nj, nm, seed=tc.seed, pid=pid)
    ckpts = Checkpoints(run_dir, tc.keep_checkpoints)
    if spec["restore"] and ckpts.restore_latest(agent, log) is None:
        raise RuntimeError(f"the learner could not restore the checkpoint the runtime restored in {run_dir}")
    steps, episodes, mse = spec["progress"]
    run = TrainingRun(cfg, run_dir, log, trajs, replay, agent, ckpts, Progress(steps, episodes, mse),
                      MetricsLog(run_dir / "metrics.jsonl"), spec["eval_limit_steps"], spec["ratio_start_steps"])
    run.port = spec["port"]
    return run


def _train(run: TrainingRun, spec: dict, counters: Counters, stop, messages) -> None:
    """LearnerCore in a loop, as the learner thread does it, with the counters and the replay from the other process."""
    core, agent, tc = LearnerCore(run), run.agent, run.cfg.train
    publish, refresh, figures = Clock(tc.snapshot_every_s), Clock(REFRESH_S), Clock(FIGURES_EVERY_S)
    parent, times, cpu, idle, t_data = spec["parent"], [], [], 0.0, math.nan
    stop = _Stop(stop, parent)
    if agent.updates > 0:                        # resumed: the collector acts with the restored policy at once
        _publish(run, counters)
    while not stop.is_set():
        if refresh():
            run.replay.refresh()
        steps = int(counters["env_steps"])
        if not core.due(steps):
            t0 = time.perf_counter()
            stop.wait(0.005)
            if not math.isnan(t_data):
                idle += time.perf_counter() - t0
            continue
        if math.isnan(t_data):
            t_data = time.monotonic()
        t0, c0, pretrain = time.perf_counter(), time.thread_time(), agent.updates == 0
        core.update(steps, stop)
        if not pretrain:                         # the first call also runs train.pretrain_updates world-model updates
            times.append(time.perf_counter() - t0)
            cpu.append(time.thread_time() - c0)  # CPU time: what the update costs whatever else the machine runs
        counters["updates"] = agent.updates
        if stop.is_set():                        # the collector has gone (or says stop): no more files from here
            break
        if agent.updates == 1 or publish():
            _publish(run, counters)
        if stop.is_set():                        # checked again: a checkpoint takes a while, and none after the end
            break
        core.periodic(steps, int(counters["episodes"]))
        since = time.monotonic() - t_data
        counters["busy"] = 1.0 - idle / since if since > 0 else math.nan
        if figures() and times:
            counters["update_ms"] = 1e3 * statistics.median(times[-50:])
            counters["run_update_ms"] = 1e3 * statistics.median(times)
            messages.put(("figures", {**run.last_metrics, "train/update_ms": counters["update_ms"],
                                      "last_eval_mse": run.progress.last_eval_mse}))
    if times:
        counters["run_update_ms"] = 1e3 * statistics.median(times)
        counters["run_update_cpu_ms"] = 1e3 * statistics.median(cpu)
    _final(run, core, counters, parent)


def _final(run: TrainingRun, core, counters: Counters, parent: int) -> None:
    """The end: wait for the collector's final counters, then checkpoint and snapshot at them.

    A collector whose process has gone gets no checkpoint from here: a resume may already be running
    in the directory, and the newest checkpoint must stay the one that resume restores.
    """
    end = time.monotonic() + FINAL_WAIT_S
    while not counters["final"] and os.getppid() == parent and time.monotonic() < end:
        time.sleep(0.01)
    if not counters["final"]:
        run.log("learner: the collector's process has gone; ending without a checkpoint")
        return
    core.checkpoint(int(counters["env_steps"]), int(counters["episodes"]))
    counters["updates"] = run.agent.updates
    counters["saved"] = 1


class _Stop:
    """Set when the runtime says stop or its process has gone (an orphan learner ends by itself)."""

    def __init__(self, stop, parent: int) -> None:
        self.stop, self.parent = stop, parent

    def is_set(self) -> bool:
        return self.stop.is_set() or os.getppid() != self.parent

    def wait(self, timeout: float) -> bool:
        return self.stop.wait(timeout) or os.getppid() != self.parent


def _publish(run: TrainingRun, counters: Counters) -> None:
    save_snapshot(run.agent, run.run_dir / SNAPSHOT, run.agent.updates, int(counters["env_steps"]))


# ----------------------------------------------------------------------------- the runtime's side

HELPER_PRIORITY = 1            # SCHED_FIFO priority of the collector process's other threads, below the collector's


def helper_priority(native_ids, on: bool) -> bool:
    """SCHED_FIFO HELPER_PRIORITY (on) or normal scheduling (off) for these threads of this process.

    The collector thread shares its interpreter with the main thread, the replay writer and the snapshot
    watcher. Each holds the GIL only for short bursts (a report, a chunk file, a snapshot load), but at
    normal priority on a loaded machine the OS may preempt it inside one, and the control thread then
    waits for the GIL until that thread runs again: milliseconds. At FIFO 1 no normal process preempts
    them, and they sleep between bursts, so they cannot starve anything. False where the OS refuses.
    """
    if not hasattr(os, "sched_setscheduler"):
        return False
    policy, prio = (os.SCHED_FIFO, HELPER_PRIORITY) if on else (os.SCHED_OTHER, 0)
    ok = True
    for tid in native_ids:
        if tid is None:
            continue
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(prio))
        except OSError:                          # no CAP_SYS_NICE, or the thread has ended
            ok = False
    return ok


class SnapshotWatcher(threading.Thread):
    """Loads snapshot.npz when the learner has written a new one and hands the acting copy to the collector.

    Waits at the pace gate first (it is the gate's bound thread), so a load starts just after a command
    has left, not while the control thread is about to act.
    """

    def __init__(self, cfg: Config, path: Path, handoff: Handoff, n_joints: int, n_muscles: int,
                 stop: threading.Event, log: Callable[[str], None], gate=None, take_existing: bool = False) -> None:
        super().__init__(name="snapshot-watcher", daemon=True)
        self.cfg, self.path, self.handoff, self.stop, self.log, self.gate = cfg, Path(path), handoff, stop, log, gate
        self.shape = (n_joints, n_muscles)
        self.seen = None if take_existing else self._stamp()    # a fresh run does not act with an old run's policy
        self.version = -1

    def _stamp(self):
        try:
            st = self.path.stat()
        except OSError:
            return None
        return st.st_ino, st.st_mtime_ns, st.st_size

    def run(self) -> None:
        if self.cfg.train.rt_priority > 0:
            helper_priority([threading.get_native_id()], True)
        while not self.stop.wait(WATCH_S):
            self.check()

    def check(self) -> bool:
        """Load and hand over the snapshot if the file changed; True if a new version went to the collector."""
        stamp = self._stamp()
        if stamp is None or stamp == self.seen:
            return False
        if self.gate is not None:
            self.gate.point()
        try:
            params, _, meta = load_snapshot(self.path)
            pid = pid_from_record(meta["pid"], *self.shape) if "pid" in meta else None
            policy = ActingPolicy.from_params(self.cfg, params, *self.shape,
                                              seed=[self.cfg.train.seed, 9, meta["version"]], pid=pid)
        except (DamagedFileError, OSError, ValueError, KeyError) as e:
            self.log(f"snapshot watcher: {self.path.name} not loaded ({e}); the collector keeps its policy")
            self.seen = stamp
            return False
        self.seen = stamp
        if meta["version"] == self.version:
            return False
        self.version = meta["version"]
        self.handoff.publish(self.version, policy)
        return True


class LearnerProcess:
    """Starts `learner_main` in a spawned process and is the runtime's handle on it."""

    def __init__(self, run: TrainingRun, n_joints: int, n_muscles: int, log: Callable[[str], None]) -> None:
        ctx = mp.get_context("spawn")             # a fresh interpreter: no threads or locks copied from this one
        self.counters, self.stop, self.messages = Counters(ctx), ctx.Event(), ctx.Queue()
        self.log, self.error, self.figures = log, None, {}
        p = run.progress
        spec = {"run_dir": str(run.run_dir), "config": to_dict(run.cfg), "n_joints": n_joints, "n_muscles": n_muscles,
                "port": run.port, "pid": None if run.agent.pid is None else pid_record(run.agent.pid),
                "restore": run.recovered.get("checkpoint_env_steps") is not None,
                "progress": (p.env_steps, p.episodes, p.last_eval_mse), "ratio_start_steps": run.ratio_start_steps,
                "eval_limit_steps": run.eval_limit_steps, "parent": os.getpid()}
        self.counters["env_steps"], self.counters["episodes"] = p.env_steps, p.episodes
        self.counters["updates"] = run.agent.updates
        self.process = ctx.Process(target=learner_main, args=(spec, self.counters, self.stop, self.messages),
                                   name="learner", daemon=True)

    def start(self) -> None:
        self.process.start()
        self.log(f"learner process: pid {self.process.pid}")

    def wait_ready(self, timeout_s: float = 300.0) -> LearnerDied | None:
        """Wait until the learner has loaded the replay and the agent (collection starts with it in place);
        a LearnerDied if it ended or took longer than `timeout_s`, else None."""
        end = time.monotonic() + timeout_s
        while not self.counters["ready"]:
            self.drain()
            if not self.process.is_alive():
                return self.died()
            if time.monotonic() > end:
                return LearnerDied(f"the learner process was not ready within {timeout_s:g} s")
            time.sleep(0.01)
        return None

    @property
    def pid(self) -> int | None:
        return self.process.pid

    def is_alive(self) -> bool:
        return self.process.is_alive()

    def busy_fraction(self) -> float:
        return self.counters["busy"] if self.counters["updates"] else math.nan

    def share(self, env_steps: int, episodes: int) -> int:
        """Give the learner the collector's counters; return the learner's update count."""
        self.counters["env_steps"], self.counters["episodes"] = env_steps, episodes
        return int(self.counters["updates"])

    def drain(self) -> None:
        """Pass on the learner's log lines and figures; keep its error, if it sent one."""
        while True:
            try:
                kind, body = self.messages.get_nowait()
            except (queue.Empty, OSError, EOFError, ValueError):
                return
            if kind == "log":
                self.log(body)
            elif kind == "figures":
                self.figures = body
            elif kind == "error":
                self.error = body

    def died(self) -> LearnerDied | None:
        """A LearnerDied when the process has ended without being asked to; else None."""
        if self.process.is_alive() or self.stop.is_set():
            return None
        self.drain()
        code = self.process.exitcode
        how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
        last = f": {self.error.strip().splitlines()[-1]}" if self.error else ""
        return LearnerDied(f"the learner process ended ({how}{last})")

    def finish(self, env_steps: int, episodes: int, timeout_s: float = FINAL_WAIT_S) -> bool:
        """Stop the learner, hand it the final counters, wait for its checkpoint; True if it saved one."""
        self.stop.set()
        self.share(env_steps, episodes)
        self.counters["final"] = 1
        self.process.join(timeout_s)
        if self.process.is_alive():
            self.log(f"learner process did not end within {timeout_s:g} s; terminating it")
            self.process.terminate()
            self.process.join(5.0)
        self.drain()
        return bool(self.counters["saved"])
