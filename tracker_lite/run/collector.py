"""The collector thread: drives the env at the device's clock and writes what happened to the replay.

Per control step (observation o_t has just arrived):
    swap in a newer policy snapshot if the learner published one (a reference swap, never a load)
    a_t = exploratory behaviour (prefill) or the snapshot's actor (explore=True)
    env.step(a_t): the command leaves, then the next observation arrives one period later
    the step's replay row goes into a ChunkWriter; full chunks go to a writer thread
The stepping and the replay rows are the episode driver's (driver.py), as in every other mode.

Nothing in the loop waits on the learner: the snapshot arrives ready (an ActingPolicy the
learner thread already built), and chunk files (fsync) are written by `BackgroundWriter`
on its own thread. A crash loses the chunk being collected (at most `train.chunk_len` steps) and,
during the few milliseconds a completed chunk takes to reach the disk, that chunk.

A full or read-only disk (`files.StorageError`) stops collection, not the data: the writer keeps
the refused chunk (and every later one) in memory and retries it, the files already written stay
as they were, and the collector ends the episode at the next step and vents. On the rig the run
then stops (re-arming needs the operator: free space, then --resume); on the simulator collection
waits, vented, until the held chunks are written, then goes on.

`PacedEnv` runs the instant simulator at its device clock (observation k arrives at
t0 + k * period / speed), measures observation-arrival-to-command latency and counts missed
periods the way `tracker_lite.hw.rig_env.RigEnv` does on the rig.
"""
from __future__ import annotations

import collections
import os
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from ..config import Config
from ..envs.safety import SafeStateError
from ..envs.spaces import action_to_kpa
from ..files import StorageError
from .driver import draw_episode, prefill_behaviour, run_episode
from .policy import residual_for
from .replay import ChunkWriter, Replay
from .schedules import Ratio


@dataclass
class Shared:
    """Counters and flags the collector, learner and monitor share (each field has one writer)."""

    stop: threading.Event = field(default_factory=threading.Event)
    env_steps: int = 0            # collector
    episodes: int = 0             # collector
    updates: int = 0              # learner
    policy_version: int = -1      # collector: version of the snapshot it acts with (-1: prefill behaviour)
    policy_published_at: float = float("nan")   # collector: monotonic time that snapshot was published
    swaps: int = 0                # collector: snapshots swapped in
    floor_waits_s: float = 0.0    # collector: time held between episodes by the ratio floor
    ratio_start_steps: int = 0    # runtime, before the threads start: env steps and updates the floor counts from
    ratio_start_updates: int = 0  # (a resumed run's, e.g. a fine-tune's own start; schedules.Ratio)
    safe_states: int = 0          # collector
    stopped_by: str | None = None  # collector: the safe state that stopped a rig run (it waits for the operator)
    events: list = field(default_factory=list)  # shutdown order ("vent", "flush", ...), for tests and logs
    errors: list = field(default_factory=list)  # (thread name, exception)


def realtime_priority(priority: int) -> str:
    """Give the calling thread SCHED_FIFO `priority` (Linux); return what it got, in words.

    Under CPU load the kernel's fair scheduler can keep a just-woken control thread waiting for
    milliseconds (measured: wake-up p99 11 ms with a busy learner on a loaded 2-core machine,
    1.7 ms with SCHED_FIFO). The thread sleeps between periods, so it cannot starve the others.
    """
    if priority <= 0:
        return "normal scheduling (train.rt_priority=0)"
    if not hasattr(os, "sched_setscheduler"):
        return "normal scheduling (no SCHED_FIFO on this platform)"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))   # 0: the calling thread
    except (PermissionError, OSError) as e:
        return (f"normal scheduling: SCHED_FIFO refused ({e.strerror or e}); grant it with "
                f"`sudo setcap cap_sys_nice+ep $(readlink -f $(which python3))` or an rtprio limit")
    return f"SCHED_FIFO priority {priority}"


class Handoff:
    """The latest policy snapshot, handed from learner to collector by reference (no lock on read)."""

    def __init__(self) -> None:
        self.latest: tuple[int, Any, float] | None = None     # (version, ActingPolicy, monotonic publish time)
        self.published = 0

    def publish(self, version: int, acting_agent: Any) -> None:
        """Make `acting_agent` (parameters already loaded) the collector's next policy."""
        self.latest = (int(version), acting_agent, time.monotonic())   # one reference assignment: atomic
        self.published += 1


def timing_summary(latencies_s, period_s: float) -> dict:
    """Median / p99 / max (ms) of observation-to-command latencies, and periods missed (latency > period)."""
    lat = np.asarray(latencies_s, np.float64) * 1000.0
    if lat.size == 0:
        return {"n": 0, "median_ms": float("nan"), "p99_ms": float("nan"), "max_ms": float("nan"), "missed": 0}
    return {"n": int(lat.size), "median_ms": float(np.median(lat)), "p99_ms": float(np.percentile(lat, 99)),
            "max_ms": float(lat.max()), "missed": int(np.sum(lat // (period_s * 1000.0)))}


class PacedEnv:
    """An instant simulator stepped at its device clock, `speed` times faster than real time.

    `step(a)` is the command leaving: it records the latency since the current observation
    arrived, advances the physics (holding the previous command for any period the host missed,
    as the device would), then sleeps until the next observation's arrival time.
    """

    def __init__(self, env, speed: float = 1.0, gate=None, lead_s: float = 0.0, hold_s: float = 0.0) -> None:
        if not (np.isfinite(speed) and speed > 0):
            raise ValueError(f"speed={speed!r}: must be a finite factor > 0 (1 = real time)")
        self.env, self.speed = env, float(speed)
        # a model.pace.Gate, closed `lead_s` before each observation until the command leaves (or `hold_s` after it)
        self.gate, self.lead_s, self.hold_s = gate, float(lead_s), float(hold_s)
        self.wall_period_s = float(env.period_s) / self.speed
        self.latencies_s: list[float] = []     # observation arrival -> command, per step (wall seconds)
        self.wake_s: list[float] = []           # observation arrival -> this thread running again (lateness)
        self.missed = 0                         # periods in which no command arrived in time
        self.vents = 0
        self._arrival = time.perf_counter()
        self._held = np.zeros(int(env.n_muscles))

    def __getattr__(self, name: str) -> Any:
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._held = np.zeros(int(self.env.n_muscles))
        self._arrival = time.perf_counter()
        return obs, info

    def step(self, action):
        t_cmd = time.perf_counter()
        if self.gate is not None:
            self.gate.open()                       # the command has left: the learner may go on
        late = t_cmd - self._arrival
        self.latencies_s.append(late)
        missed = int(late // self.wall_period_s)
        for _ in range(min(missed, 10)):           # the device held the last command through missed periods
            self.env.step(self._held)
        self.missed += missed
        out = self.env.step(action)
        self._held = np.asarray(action, np.float64).copy()
        tick = self._arrival + (missed + 1) * self.wall_period_s
        if self.gate is not None:
            left = tick - self.lead_s - time.perf_counter()
            if left > 0:
                time.sleep(left)
            self.gate.close(self.lead_s + self.hold_s)   # the learner steps aside until the command leaves
        left = tick - time.perf_counter()
        if left > 0:
            time.sleep(left)
        self.wake_s.append(time.perf_counter() - tick)
        self._arrival = tick                       # the device sent the observation at its tick
        return out

    def vent(self) -> None:
        """Zero pressure from now on (the simulator's VENT); counted so tests can see it happened."""
        self.vents += 1
        self._held = np.zeros(int(self.env.n_muscles))
        inner = getattr(self.env, "vent", None)
        if inner is not None:
            inner()

    def timing(self) -> dict:
        return timing_summary(self.latencies_s, self.wall_period_s)

    def close(self) -> None:
        close = getattr(self.env, "close", None)
        if close is not None:
            close()


STORAGE_RETRY_S = 1.0       # how often the writer retries chunks a full disk refused
WAIT_SAY_PERIODS = 5         # a wait longer than this many control periods says what it waits for
STORAGE_CLOSE_WAIT_S = 10.0  # at the end of a run, how long it keeps retrying them (the operator may free space)


class BackgroundWriter:
    """Writes completed chunks to the replay on its own thread (fsync stays out of the control loop).

    Has the `add(data)` of a Replay, so a ChunkWriter can flush into it. A chunk the disk refuses
    (StorageError) is held, in order with the ones after it, and retried every `STORAGE_RETRY_S`
    and at each new chunk; `storage_error` is the refusal while any is held (None otherwise).
    """

    def __init__(self, replay: Replay, log: Callable[[str], None]) -> None:
        self.replay, self.log = replay, log
        self.chunks = 0
        self.steps = 0
        self.errors = 0
        self.storage_error: StorageError | None = None
        self.unwritten_steps = 0                 # steps still held when the writer stopped (the disk stayed full)
        self._held: collections.deque = collections.deque()
        self._q: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="replay-writer", daemon=True)
        self._thread.start()

    def add(self, data: dict) -> None:
        self._q.put(data)

    @property
    def held_steps(self) -> int:
        return sum(len(d["obs"]) for d in list(self._held))

    def _run(self) -> None:
        while True:
            try:
                data = self._q.get(timeout=STORAGE_RETRY_S if self._held else None)
            except queue.Empty:
                data = ()                        # time to retry what the disk refused
            if data is None:
                self._write_held()
                if self._held:
                    self.log(f"replay: {self.held_steps} steps wait for space; retrying for up to "
                             f"{STORAGE_CLOSE_WAIT_S:g} s before the run ends")
                end = time.monotonic() + STORAGE_CLOSE_WAIT_S
                while self._held and time.monotonic() < end:
                    time.sleep(min(STORAGE_RETRY_S, max(0.0, end - time.monotonic())))
                    self._write_held()
                if self._held:
                    self.unwritten_steps = self.held_steps
                    self.log(f"replay: {self.unwritten_steps} steps ({len(self._held)} chunk(s)) could not be written "
                             f"before the run ended ({self.storage_error.strerror}); the files written before are intact")
                return
            if isinstance(data, dict):
                self._held.append(data)
            self._write_held()

    def _write_held(self) -> None:
        while self._held:
            data = self._held[0]
            try:
                self.replay.add(data)
            except StorageError as e:
                if self.storage_error is None:
                    self.log(f"replay: {e.strerror}; the chunk is held in memory and retried every {STORAGE_RETRY_S:g} s")
                self.storage_error = e
                return
            except Exception as e:  # noqa: BLE001 - a bad chunk must not stop collection
                self.errors += 1
                self.log(f"replay: chunk of {len(data.get('obs', []))} steps not written ({e})")
            else:
                self.chunks += 1
                self.steps += len(data["obs"])
            self._held.popleft()
        if self.storage_error is not None:
            self.storage_error = None
            self.log("replay: the disk takes writes again; every held chunk is written")

    def close(self) -> None:
        """Write everything queued (one last try for held chunks), then stop the thread."""
        self._q.put(None)
        self._thread.join()


class LatestPolicy:
    """The training behaviour after prefill: the newest published snapshot, sampled (explore=True).

    Swaps in a newer snapshot at every step (a reference swap) and keeps its recurrent state across
    the swap, so a new policy takes over mid-episode without a reset.
    """

    def __init__(self, collector: "Collector") -> None:
        self.collector, self.p_limit = collector, collector.cfg.env.p_limit_kpa
        self.carry = None

    def reset(self) -> None:
        self.carry = self.collector.policy.init_state(1)
        self.residual = residual_for(self.collector.policy)      # tracker+pid: one PID state across swaps
        if self.residual is not None:
            self.residual.reset()

    def act(self, obs, tau_raw) -> np.ndarray:
        self.collector.swap()
        self.carry, a = self.collector.policy.act(self.carry, obs[None], tau_raw[None], explore=True)
        if self.residual is not None:
            return self.residual.command(self.carry, a[0], obs, tau_raw)
        return action_to_kpa(a[0], self.p_limit)


class Collector(threading.Thread):
    """Drives `tracking` (TrackingEnv over SafetyWrapper over the device) with the episode driver until stopped."""

    def __init__(self, cfg: Config, tracking, safety, shared: Shared, handoff: Handoff, writer: ChunkWriter,
                 trajectories: list, rng: np.random.Generator, log: Callable[[str], None],
                 auto_rearm: bool = False, between_episodes: Callable | None = None) -> None:
        super().__init__(name="collector", daemon=True)
        self.cfg, self.tracking, self.safety = cfg, tracking, safety
        self.shared, self.handoff, self.writer = shared, handoff, writer
        self.trajs, self.rng, self.log, self.auto_rearm = trajectories, rng, log, auto_rearm
        self.between_episodes = between_episodes   # (policy, version) -> safe state or None: a rig's periodic eval
        self.policy = None
        self.scheduling = "not started"

    def run(self) -> None:
        sh = self.shared
        self.scheduling = realtime_priority(self.cfg.train.rt_priority)
        self.log(f"collector thread: {self.scheduling}")
        try:
            while not sh.stop.is_set():
                if sh.env_steps >= self.cfg.train.steps:
                    sh.stop.set()
                    break
                self._hold_for_floor()
                if self._storage_refused() is not None:
                    self._hold_for_storage()
                if not sh.stop.is_set() and self.between_episodes is not None:
                    self.swap()
                    stopped = self.between_episodes(self.policy, sh.policy_version)
                    if stopped is not None:
                        self._after_safe_state(stopped)
                if not sh.stop.is_set():
                    self._episode()
        except BaseException as e:  # noqa: BLE001 - reported by the runtime, which stops everything
            sh.errors.append(("collector", e))
            sh.stop.set()
        finally:
            self.safety.vent()                  # vent first, then keep what was collected
            sh.events.append("vent")
            self.writer.flush()
            sh.events.append("flush")

    def swap(self) -> None:
        latest = self.handoff.latest           # one reference read: never blocks
        if latest is not None and latest[0] != self.shared.policy_version:
            self.policy = latest[1]
            self.shared.policy_version, self.shared.policy_published_at = latest[0], latest[2]
            self.shared.swaps += 1

    def _hold_for_floor(self) -> None:
        """Between episodes only: wait (vented) while the learner is a whole update below train.ratio_floor.

        The floor counts from where this run started (a resume's own start, schedules.Ratio) and in whole updates,
        as the learner's cap does: with the cap at or above the floor, an update is then always due to the learner
        whenever the collector holds, so the two never wait for each other.
        """
        tc, sh = self.cfg.train, self.shared
        if tc.ratio_floor <= 0:
            return
        floor = Ratio(tc.ratio_floor, tc.prefill_steps, sh.ratio_start_steps, sh.ratio_start_updates)
        t0, vented, said = time.monotonic(), False, False
        while not sh.stop.is_set() and floor.due(sh.env_steps, sh.updates) > 0:
            if not vented:
                self.safety.vent()
                vented = True
            if not said and time.monotonic() - t0 > WAIT_SAY_PERIODS * self.cfg.env.control_period_s:
                self.log(f"collector: holding (vented) for the learner: {sh.updates} updates, train.ratio_floor "
                         f"{tc.ratio_floor:g} needs {int(floor.target(sh.env_steps))} at {sh.env_steps} env steps")
                said = True
            sh.stop.wait(0.02)
        if said and not sh.stop.is_set():
            self.log(f"collector: the learner reached {sh.updates} updates after {time.monotonic() - t0:.1f} s; "
                     "collection goes on")
        sh.floor_waits_s += time.monotonic() - t0 if vented else 0.0

    def _after_step(self) -> bool:
        sh = self.shared
        sh.env_steps += 1
        if sh.env_steps >= self.cfg.train.steps:
            sh.stop.set()
        return not sh.stop.is_set() and self._storage_refused() is None

    def _storage_refused(self) -> StorageError | None:
        """The disk's refusal while the replay writer holds chunks it could not write (None: writes go through)."""
        return getattr(self.writer.replay, "storage_error", None)

    def _hold_for_storage(self) -> None:
        """Vent; on the rig stop the run (the operator re-arms), on the simulator wait until the held chunks are written."""
        err, sh = self._storage_refused().strerror, self.shared
        self.safety.vent()
        sh.events.append("storage_vent")
        if not self.auto_rearm:
            sh.safe_states += 1
            sh.stopped_by = "storage"
            self.log(f"collector: {err}. Collection stopped in the safe state (muscles vented); the chunks held in "
                     f"memory are written as soon as the disk takes them")
            sh.stop.set()
            return
        self.log(f"collector: {err}. Collection paused (vented) until the held chunks are written")
        while not sh.stop.is_set() and self._storage_refused() is not None:
            sh.stop.wait(0.05)
        if not sh.stop.is_set():
            self.log("collector: the held chunks are written; collection goes on")

    def _episode(self) -> None:
        cfg, sh = self.cfg, self.shared
        self.swap()
        traj, seed = draw_episode(self.trajs, self.rng)
        if sh.env_steps < cfg.train.prefill_steps or self.policy is None:
            behaviour = prefill_behaviour(cfg, self.safety, sh.episodes, self.rng)
        else:
            behaviour = LatestPolicy(self)
        try:
            log = run_episode(self.tracking, behaviour, traj, seed, replay=self.writer,
                              p_limit_kpa=cfg.env.p_limit_kpa, after_step=self._after_step)
        except SafeStateError as e:
            self._after_safe_state(e.reason)
            return
        sh.episodes += 1
        if log.stopped_by not in (None, "stop"):
            self._after_safe_state(log.stopped_by)

    def _after_safe_state(self, reason: str) -> None:
        self.shared.safe_states += 1
        if self.auto_rearm:                    # the simulator has no person attached: re-arm and go on
            self.safety.acknowledge()
            self.log(f"simulator: safe state ({reason}) acknowledged automatically; collection continues")
        else:
            self.log(f"collector: stopping after the safe state ({reason}); acknowledge on the rig and --resume")
            self.shared.stopped_by = reason
            self.shared.stop.set()
