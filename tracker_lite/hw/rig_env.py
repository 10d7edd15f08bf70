"""The rig as an env with the simulator's API, over docs/protocol.md.

`open_rig_env(port, cfg)` opens the port, waits for HELLO and returns a `RigEnv`:
- `reset()` VENTs if armed, lets the finger settle, then ARMs with the user's limits
  (`cfg.env.p_limit_kpa` per muscle, the hard angle range `safe_range_deg`, the slew limit
  `cfg.env.rate_limit_kpa_s` times the period) and returns the first armed TELEM as
  obs = [angle_deg (n), velocity_dps (n), pressure_kpa (m)];
- `step(action_kpa)` answers the latest TELEM with one CMD (`ttl_ms` 250 from that TELEM's
  `t_ms`, each set-point within the slew limit of the previous CMD on the wire), then waits
  for the next TELEM: the device is the clock of the loop. Angular velocity is the difference
  of successive TELEM angles over their device `t_ms`.
Every link-level safe-state trigger of docs/protocol.md section 4 (telemetry stops for 3
periods, serial exception or write timeout, a burst of bad frames, a new boot_id, a fault
bit or a vented state in TELEM, a NACK, `MISSED_LIMIT` overrun steps in a row) sends VENT (best effort) and raises
`SafeStateError`; `SafetyWrapper` turns that into a truncated episode. After a link fault
(telemetry stopped, serial exception, write timeout) a reconnect loop looks for the rig in the
background, reopening the port with backoff, until a HELLO comes: `recover()` (the operator's
acknowledge) then takes it at once. Nothing re-arms without the operator. Deadlines run on
`time.monotonic`, never on the wall clock.
"""
from __future__ import annotations

import sys
import threading
import time
from collections import deque
from typing import Callable

import numpy as np

from ..envs.plausibility import config_response
from ..envs.safety import DEFAULT_RATE_LIMIT_KPA_S, SafeStateError, sigterm_as_interrupt
from ..envs.spaces import Box
from . import protocol as P
from .serial_link import Down, LinkError, SerialLink

TTL_MS = 250                 # docs/protocol.md 4: about 2.5 periods
STALE_PERIODS = 3            # no valid TELEM for 3 periods -> safe state
BURST_BAD_FRAMES = 8         # more than this many dropped frames ...
BURST_WINDOW_TELEMS = 10     # ... within the last 10 TELEM intervals (device time) -> safe state
ACK_WAIT_S = 1.0
SETTLE_S = 1.0               # device seconds vented between episodes (finger relaxes)
DEFAULT_ANGLE_MARGIN_DEG = 10.0
MISSED_LIMIT = 3             # this many steps in a row answered more than one period late -> safe state
LINK_REASONS = ("telemetry_stopped", "link_down", "write_timeout")   # safe states that start the reconnect loop
RECONNECT_BACKOFF_S = (0.25, 5.0)   # first and longest wait between reconnect attempts (doubling)


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


class RigEnv:
    """A docs/protocol.md rig with the FingerEnv API; raises SafeStateError after venting on triggers."""

    def __init__(self, link: SerialLink, p_limit_kpa: float, angle_range_deg: tuple[float, float],
                 safe_range_deg: tuple[float, float] | None = None, *, settle_s: float = SETTLE_S,
                 rate_limit_kpa_s: float = DEFAULT_RATE_LIMIT_KPA_S, log: Callable[[str], None] | None = None):
        hello = link.hello
        if hello is None:
            raise ValueError("RigEnv needs a link that has completed the HELLO handshake")
        self.link, self.hello, self.boot_id = link, hello, hello.boot_id
        self.log = log or _stderr
        self.n_joints, self.n_muscles = hello.n, hello.m
        self.period_s = hello.period_ms / 1000.0
        self.settle_s = settle_s
        self.limit_raw = P.pressure_limit_to_wire(p_limit_kpa)
        for j, ceiling in enumerate(hello.p_ceiling):
            if self.limit_raw > ceiling:
                raise ValueError(
                    f"env.p_limit_kpa={p_limit_kpa:g} kPa is above the rig's ceiling "
                    f"{P.pressure_from_wire(ceiling):g} kPa for muscle {j}: lower env.p_limit_kpa")
        self.p_limit_kpa = P.pressure_from_wire(self.limit_raw)
        self.slew_raw = P.slew_to_wire(float(rate_limit_kpa_s) * self.period_s)     # per CMD (one per period)
        self.rate_limit_kpa_s = P.pressure_from_wire(self.slew_raw) / self.period_s
        self.angle_range_deg = _check_range("angle_range_deg", angle_range_deg)
        self.safe_range_deg = _check_range("safe_range_deg", safe_range_deg or widen(angle_range_deg))
        lo, hi = self.safe_range_deg
        if not (lo <= self.angle_range_deg[0] and self.angle_range_deg[1] <= hi):
            raise ValueError(f"safe_range_deg {self.safe_range_deg} must contain angle_range_deg "
                             f"{self.angle_range_deg}")
        self._arm_range = (P.angle_to_wire(lo), P.angle_to_wire(hi))
        n, m = self.n_joints, self.n_muscles
        self.observation_space = Box(
            np.array([lo] * n + [-1000.0] * n + [0.0] * m), np.array([hi] * n + [1000.0] * n + [self.p_limit_kpa] * m),
            tuple(f"angle{j}" for j in range(n)) + tuple(f"velocity{j}" for j in range(n))
            + tuple(("p_flexor", "p_extensor")[i] if m == 2 else f"p{i}" for i in range(m)),
            ("deg",) * n + ("deg/s",) * n + ("kPa",) * m)
        self.action_space = Box(np.zeros(m), np.full(m, self.p_limit_kpa),
                                tuple(("flexor", "extensor")[i] if m == 2 else f"muscle{i}" for i in range(m)),
                                ("kPa",) * m)
        self.armed = False
        self._vent_warned = False
        self.latencies_s: list[float] = []       # TELEM arrival -> CMD written, per step
        self.counters = {"telem": 0, "late_telem": 0, "steps": 0, "overruns": 0, "slew_limited": 0, "skipped": 0,
                         "late_skipped": 0}
        self._missed_in_a_row = 0
        self._sent_raw = (0,) * self.n_muscles      # the last CMD's set-points on the wire (0 after ARM)
        self._held_until: int | None = None         # device ms at which the last CMD's hold ends (None: no CMD yet)
        self._seen_t_ms: int | None = None          # t_ms of the newest armed TELEM (a repeat is a stale sensor)
        self._reconnector: threading.Thread | None = None
        self._stop_reconnect = threading.Event()
        self._back: P.Hello | None = None            # the HELLO the reconnect loop found
        self._drops_per_interval: deque = deque(maxlen=BURST_WINDOW_TELEMS)
        self._dropped_seen: int | None = None
        self._last: tuple[float, P.Telem] | None = None     # (arrival perf_counter, TELEM)
        self._vel = np.zeros(n)
        self._t0_ms = 0

    # ------------------------------------------------------------------ safe state
    def vent(self) -> None:
        """Send VENT (best effort: the device watchdog vents anyway if it cannot be sent)."""
        self.armed = False
        if not self.link.alive:
            if not self._vent_warned:
                self.log(f"rig: link down, VENT cannot be sent; the device watchdog vents within "
                         f"{self.hello.watchdog_ms} ms")
            self._vent_warned = True
            return
        try:
            self.link.send(P.Vent())
        except LinkError as e:
            self.log(f"rig: VENT not sent ({e}); the device watchdog vents within "
                     f"{self.hello.watchdog_ms} ms")

    def _safe(self, reason: str, message: str) -> SafeStateError:
        self.vent()
        if reason in LINK_REASONS:
            self._start_reconnect()
        return SafeStateError(reason, message)

    # ------------------------------------------------------------------ reconnect loop
    def _start_reconnect(self) -> None:
        """After a link fault, look for the rig in the background (never arming it): a fresh HELLO is then
        ready when the operator acknowledges. docs/protocol.md 4.2."""
        if self._reconnector is not None and self._reconnector.is_alive():
            return
        self._back, self._stop_reconnect = None, threading.Event()
        self._reconnector = threading.Thread(target=self._reconnect_loop, args=(self._stop_reconnect,),
                                             name=f"reconnect {self.link.path}", daemon=True)
        self._reconnector.start()

    def _reconnect_loop(self, stop: threading.Event) -> None:
        """Handshake until a HELLO comes (reopening the port between attempts, backing off); then say so."""
        wait, attempts = RECONNECT_BACKOFF_S[0], 0
        while not stop.is_set():
            attempts += 1
            try:
                if not self.link.alive:
                    self.link.close()
                    self.link.open()
                hello = self.link.handshake()
            except Exception as e:  # noqa: BLE001 - LinkError, SerialException, OSError: try again later
                if attempts == 1:
                    self.log(f"rig: looking for the rig at {self.link.path} (every {RECONNECT_BACKOFF_S[0]:g} to "
                             f"{RECONNECT_BACKOFF_S[1]:g} s; check the cable): {e}")
                self.link.close()
                stop.wait(wait)
                wait = min(2 * wait, RECONNECT_BACKOFF_S[1])
                continue
            self._back = hello
            self.log(f"rig: back at {self.link.path} after {attempts} attempt(s) (boot_id 0x{hello.boot_id:08x}), "
                     f"vented; re-arming needs the operator")
            return

    def _end_reconnect(self, wait_s: float = 0.0) -> P.Hello | None:
        """Wait up to `wait_s` for the reconnect loop's HELLO, then stop the loop; the HELLO or None."""
        t = self._reconnector
        if t is None:
            return None
        t.join(wait_s)
        self._stop_reconnect.set()
        t.join(5.0)
        self._reconnector = None
        return self._back

    def recover(self, wait_s: float = 120.0) -> None:
        """After a safe state (the operator acknowledged it): take the HELLO the reconnect loop found (waiting
        up to `wait_s` for it), or reconnect / re-handshake now. Does not arm."""
        if self._reconnector is not None:
            if self._end_reconnect(wait_s) is None:
                raise SafeStateError("link_down", f"the rig at {self.link.path} did not come back within {wait_s:g} s")
        elif not self.link.alive:
            if not self.link.reconnect(lambda msg: True, give_up_s=wait_s):
                raise SafeStateError("link_down", f"the rig at {self.link.path} did not come back")
        else:
            self.link.handshake()
        self.hello, self.boot_id = self.link.hello, self.link.hello.boot_id
        self._vent_warned = False

    # ------------------------------------------------------------------ events
    def _next_telem(self, after: float | None = None) -> tuple[float, P.Telem]:
        """Newest TELEM (arrived after `after`), checking every event on the way; raises on triggers.
        If several are queued (the host was slow), the newest is answered, so a CMD's `ref_t_ms` is as
        recent as the host can make it; the older ones count as late."""
        wait = STALE_PERIODS * self.period_s
        deadline = time.monotonic() + wait
        found: tuple[float, P.Telem] | None = None
        while True:
            if found is not None and not self.link.pending():
                return found
            left = deadline - time.monotonic()
            ev = self.link.get(0.0 if found is not None else max(0.0, left)) if found or left > 0 else None
            if ev is None and found is not None:
                return found
            if ev is None:
                raise self._safe("telemetry_stopped",
                                 f"no valid TELEM from {self.link.path} for {wait * 1000:.0f} ms "
                                 f"({STALE_PERIODS} periods); dropped frames so far: {self.link.decoder.dropped}")
            msg = self._event(ev)
            if msg is None:
                continue
            if after is not None and ev.t < after:
                self.counters["late_telem"] += 1     # arrived while the policy was still thinking
                continue
            if found is not None:
                self.counters["late_telem"] += 1     # a newer one was queued behind it
            found = (ev.t, msg)

    def _newest_queued(self) -> tuple[float, P.Telem] | None:
        """The newest TELEM already queued (no waiting), every event on the way checked; None if none."""
        found = None
        while self.link.pending():
            ev = self.link.get(0.0)
            if ev is None:
                break
            msg = self._event(ev)
            if msg is not None:
                found = (ev.t, msg)
        return found

    def _event(self, ev) -> P.Telem | None:
        """Check one event from the link; a TELEM (checked) is returned, triggers raise, the rest is None."""
        if isinstance(ev, Down):
            raise self._safe("link_down", f"the device at {self.link.path} vanished "
                                          f"(unplugged or port closed): {ev.error}")
        msg = ev.frame.msg
        if isinstance(msg, P.Hello):
            if msg.boot_id != self.boot_id:
                raise self._safe("device_reset",
                                 f"the rig rebooted (boot_id 0x{self.boot_id:08x} -> 0x{msg.boot_id:08x}); "
                                 f"it is vented and will not be re-armed without the operator")
            return None
        if isinstance(msg, P.Nack):
            raise self._safe("nack", f"the rig refused {P.TYPE_NAMES.get(msg.ack_type, msg.ack_type)} "
                                     f"seq {msg.ack_seq}: NACK {msg.reason} "
                                     f"({P.NACK_NAMES.get(msg.reason, 'unknown reason')}){self._disarmed_hint(msg)}")
        if not isinstance(msg, P.Telem):
            return None
        self.counters["telem"] += 1
        self._check_telem(msg)
        return msg

    def _check_telem(self, msg: P.Telem) -> None:
        dropped = self.link.decoder.dropped
        seen = dropped if self._dropped_seen is None else self._dropped_seen
        self._drops_per_interval.append(dropped - seen)       # bad frames since the previous TELEM
        self._dropped_seen = dropped
        if sum(self._drops_per_interval) > BURST_BAD_FRAMES:
            raise self._safe("bad_frames", f"burst of bad frames: {sum(self._drops_per_interval)} dropped in "
                                           f"the last {len(self._drops_per_interval)} periods "
                                           f"({self.link.decoder.counts})")
        if not self.armed:
            return
        if msg.faults:
            raise self._safe("fault", f"the rig reports fault 0x{msg.faults:04x}: {P.describe_faults(msg.faults)}")
        if msg.state != 1:
            raise self._safe("disarmed", "the rig vented and disarmed itself without reporting a fault")
        last, self._seen_t_ms = self._seen_t_ms, msg.t_ms
        if last is not None and P.age_ms(msg.t_ms, last) <= 0:     # on every TELEM, not only the ones answered
            raise self._safe("sensor_stale", f"the sensor reading stopped updating: the rig's TELEM time stamp "
                                             f"stayed at {last} ms (a stalled sensor task resending its sample?); "
                                             f"check the sensor and its cable")

    def _obs(self, telem: P.Telem, prev: P.Telem | None) -> np.ndarray:
        angle = np.array([P.angle_from_wire(a) for a in telem.angle])            # (n,)
        if prev is not None:
            dt_ms = (telem.t_ms - prev.t_ms) & P.U32_MAX
            if dt_ms > 0:
                prev_angle = np.array([P.angle_from_wire(a) for a in prev.angle])
                self._vel = (angle - prev_angle) / (dt_ms / 1000.0)
        pressure = np.array([P.pressure_from_wire(p) for p in telem.pressure])    # (m,)
        return np.concatenate([angle, self._vel, pressure])                      # (2n+m,)

    def _info(self, telem: P.Telem) -> dict:
        return {"t_s": ((telem.t_ms - self._t0_ms) & P.U32_MAX) / 1000.0, "device_t_ms": telem.t_ms,
                "true_angle_deg": np.full(self.n_joints, np.nan)}

    # ------------------------------------------------------------------ env API
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Vent and settle if armed, ARM with the user's limits, return the first armed obs."""
        del seed, options                       # the real world has no seed
        if self.armed:
            self._settle()
        self._drops_per_interval.clear()        # a burst that ended the last episode is history
        self._dropped_seen = None
        seq, _ = self._send(P.Arm((self.limit_raw,) * self.n_muscles, (self._arm_range[0],) * self.n_joints,
                                  (self._arm_range[1],) * self.n_joints, (self.slew_raw,) * self.n_muscles))
        self._await_ack(seq, P.ARM)
        self.armed, self._seen_t_ms = True, None
        self._missed_in_a_row, self._sent_raw, self._held_until = 0, (0,) * self.n_muscles, None
        t, telem = self._next_telem()           # after the ACK: armed telemetry, checked
        self._t0_ms = telem.t_ms
        self._vel = np.zeros(self.n_joints)
        self._last = (t, telem)
        return self._obs(telem, None), self._info(telem)

    def _settle(self) -> None:
        self.vent()
        end = time.monotonic() + 5.0
        waited_ms, prev = 0, None
        while waited_ms < self.settle_s * 1000 and time.monotonic() < end:
            _, telem = self._next_telem()
            if prev is not None:
                waited_ms += (telem.t_ms - prev.t_ms) & P.U32_MAX
            prev = telem

    def _await_ack(self, seq: int, mtype: int) -> None:
        deadline = time.monotonic() + ACK_WAIT_S
        while time.monotonic() < deadline:
            ev = self.link.get(deadline - time.monotonic())
            if ev is None:
                break
            if isinstance(ev, Down):
                raise self._safe("link_down", f"the device at {self.link.path} vanished: {ev.error}")
            msg = ev.frame.msg
            if isinstance(msg, P.Hello) and msg.boot_id != self.boot_id:
                raise self._safe("device_reset", f"the rig rebooted (boot_id 0x{self.boot_id:08x} -> "
                                                 f"0x{msg.boot_id:08x}) before it was armed")
            if isinstance(msg, P.Ack) and msg.ack_seq == seq:
                return
            if isinstance(msg, P.Nack) and msg.ack_seq == seq:
                hint = {P.R_FAULT_LATCHED: " (a sensor or pressure fault persists: check the rig)",
                        P.R_ABOVE_CEILING: " (lower env.p_limit_kpa)"}.get(msg.reason, "")
                raise self._safe("nack", f"the rig refused {P.TYPE_NAMES[mtype]}: NACK {msg.reason} "
                                         f"({P.NACK_NAMES.get(msg.reason, 'unknown reason')}){hint}")
        raise self._safe("no_ack", f"no ACK for {P.TYPE_NAMES[mtype]} within {ACK_WAIT_S:g} s")

    def _disarmed_hint(self, nack: P.Nack) -> str:
        """Why an armed rig answers "not armed": it disarmed itself; the longest silence between this host's frames
        says whether its watchdog had cause (the host stalled) or a fault vented it."""
        if nack.reason != P.R_NOT_ARMED:
            return ""
        times = [t for t, _, _ in self.link.sent]
        gap_ms = max((b - a for a, b in zip(times, times[1:])), default=0.0) * 1000.0
        wd = self.hello.watchdog_ms
        why = (f"this host sent nothing for {gap_ms:.0f} ms, more than the device's {wd} ms watchdog: the host "
               f"stalled (CPU load, swapping, a blocked process); give the control loop a core of its own"
               if gap_ms > wd else f"the longest gap between this host's frames was {gap_ms:.0f} ms, within its "
               f"{wd} ms watchdog: a device fault vented it (its next TELEM carries the fault bits)")
        return f"; the rig disarmed itself since its last command: {why}"

    def _send(self, msg: P.Message) -> tuple[int, float]:
        try:
            return self.link.send(msg)
        except LinkError as e:
            what = "the device vanished (unplugged or port closed)" if e.reason == "link_down" else "link fault"
            raise self._safe(e.reason, f"{what}: {e}") from None

    def step(self, action_kpa):
        """One CMD answering the latest TELEM, then the next TELEM; returns (obs, 0.0, False, False, info)."""
        if not self.armed or self._last is None:
            raise SafeStateError("not_armed", "RigEnv.step called while the rig is not armed: call reset()")
        a = np.asarray(action_kpa, dtype=np.float64).reshape(self.n_muscles)   # (m,)
        if not np.all(np.isfinite(a)):
            raise self._safe("non_finite_action", f"non-finite action {a}")
        want = tuple(P.pressure_cmd_to_wire(float(x), self.limit_raw) for x in a)
        t_arrival, seen = self._last             # the TELEM the action was computed from
        if time.perf_counter() - t_arrival > self.period_s:
            self.counters["overruns"] += 1
            self._missed_in_a_row += 1
            if self._missed_in_a_row >= MISSED_LIMIT:
                raise self._safe("overrun", f"the control loop answered {MISSED_LIMIT} TELEMs in a row more than "
                                            f"one period ({self.period_s * 1000:.0f} ms) late; the host is too "
                                            f"slow for this rig (a busy learner or disk?)")
        else:
            self._missed_in_a_row = 0
        newer = self._newest_queued()            # one came in while the policy thought (matrix row T2)
        if newer is not None:                    # the action answers an older state: never sent with a fresh ttl
            return self._skip_late(seen, newer)
        prev = self._last[1]
        lo_hi = self._slew_window(prev.t_ms)
        if lo_hi is None:                        # no set-point is safe whatever the device holds on arrival
            _, t_sent = self._send(P.Ping())     # ... so none is sent: the watchdog is fed, the ttl runs out
            self.counters["skipped"] += 1
            pressure = self._sent_raw
        else:
            pressure = tuple(max(lo, min(hi, w)) for (lo, hi), w in zip(lo_hi, want))
            self.counters["slew_limited"] += pressure != want
            _, t_sent = self._send(P.Cmd(TTL_MS, prev.t_ms, pressure))
            self._sent_raw, self._held_until = pressure, (prev.t_ms + TTL_MS) & P.U32_MAX
        self.latencies_s.append(t_sent - t_arrival)
        t, telem = self._next_telem(after=t_sent)
        self._last = (t, telem)
        self.counters["steps"] += 1
        obs = self._obs(telem, prev)
        info = self._info(telem)
        info["cmd_kpa"] = np.array(pressure) * P.PRESSURE_LSB_KPA
        return obs, 0.0, False, False, info

    def _skip_late(self, seen: P.Telem, newer: tuple[float, P.Telem]):
        """Skip a step whose action was computed from `seen` when a newer TELEM is already here: PING (the device
        holds its set-point until that CMD's own ttl runs out), count it, and return the newer TELEM at once so the
        next action is computed from it."""
        _, t_sent = self._send(P.Ping())
        self.counters["late_telem"] += 1
        self.counters["skipped"] += 1
        self.counters["late_skipped"] += 1
        self.latencies_s.append(t_sent - self._last[0])
        self._last = newer
        self.counters["steps"] += 1
        telem = newer[1]
        obs = self._obs(telem, seen)
        info = self._info(telem)
        info["cmd_kpa"] = np.array(self._sent_raw) * P.PRESSURE_LSB_KPA
        info["skipped"] = "late"
        return obs, 0.0, False, False, info

    def _slew_window(self, ref_t_ms: int) -> list[tuple[int, int]] | None:
        """Per muscle, the (lo, hi) raw set-points within `slew_raw` of whatever the device may hold when a
        CMD answering the TELEM of `ref_t_ms` arrives; None if, for some muscle, no set-point is.

        The device moves each set-point at most `slew` from what its valve holds at that moment: the last
        CMD's set-point until that CMD's ttl runs out (its `ref_t_ms` + `ttl_ms`), 0 after. The TELEM
        answered tells which: at or past the end of the hold, 0; a period or more before it, the last
        set-point (the CMD arrives in time unless it is delayed by a period); in between, either."""
        zeros = (0,) * self.n_muscles
        if self._held_until is None or P.age_ms(ref_t_ms, self._held_until) >= 0:
            bases = [zeros]                               # after ARM, or the last CMD's ttl has run out
        elif P.age_ms(self._held_until, ref_t_ms) >= self.hello.period_ms:
            bases = [self._sent_raw]
        else:
            bases = [self._sent_raw, zeros]
        s = self.slew_raw
        window = [(max(0, *(b[i] - s for b in bases)), min(self.limit_raw, *(b[i] + s for b in bases)))
                  for i in range(self.n_muscles)]
        return None if any(lo > hi for lo, hi in window) else window

    def timing(self) -> dict:
        """Median / p99 / max of TELEM-arrival-to-CMD-written latency (ms) over all steps."""
        if not self.latencies_s:
            return {"n": 0}
        lat = np.array(self.latencies_s) * 1000.0
        return {"n": int(lat.size), "median_ms": float(np.median(lat)),
                "p99_ms": float(np.percentile(lat, 99)), "max_ms": float(lat.max())}

    def close(self) -> None:
        """Stop the reconnect loop, VENT, report the link's figures, close the port."""
        self._end_reconnect()
        try:
            self.vent()
            time.sleep(0.05)                     # let the VENT leave before the port closes
            tm = self.timing()
            if tm["n"]:
                self.log(f"rig: {tm['n']} steps, TELEM->CMD median {tm['median_ms']:.2f} ms, "
                         f"p99 {tm['p99_ms']:.2f} ms; late TELEMs {self.counters['late_telem']}; "
                         f"dropped frames {self.link.decoder.dropped} {self._drop_summary()}")
        finally:
            self.link.close()

    def _drop_summary(self) -> str:
        c = self.link.decoder.counts
        parts = [f"{k}={c[k]}" for k in P.DROP_REASONS if c[k]]
        return f"({', '.join(parts)})" if parts else ""

    def __enter__(self) -> "RigEnv":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _check_range(what: str, rng) -> tuple[float, float]:
    lo, hi = float(rng[0]), float(rng[1])
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise ValueError(f"{what} ({lo}, {hi}) deg: must be finite with lo < hi")
    return lo, hi


def widen(rng, margin: float = DEFAULT_ANGLE_MARGIN_DEG) -> tuple[float, float]:
    """Until a calibration profile gives the hard range: the target range widened by `margin` deg."""
    return (float(rng[0]) - margin, float(rng[1]) + margin)


def open_rig_env(port: str, cfg, *, angle_range_deg: tuple[float, float] | None = None,
                 safe_range_deg: tuple[float, float] | None = None, hello_timeout: float = 2.0,
                 log: Callable[[str], None] | None = None) -> RigEnv:
    """Open `port`, wait for HELLO, return a vented, not yet armed RigEnv (reset() arms it).

    `angle_range_deg` is the range targets may use (default: cfg.task's, like the simulator's);
    `safe_range_deg` the hard limit sent in ARM and checked by SafetyWrapper (default: 10 deg wider).
    """
    log = log or _stderr
    sigterm_as_interrupt()                  # systemd stop / kill -> KeyboardInterrupt -> VENT on the way out
    link = SerialLink(port, log=log)
    try:
        link.handshake(hello_timeout)
        rng = angle_range_deg or (cfg.task.angle_min_deg, cfg.task.angle_max_deg)
        env = RigEnv(link, cfg.env.p_limit_kpa, rng, safe_range_deg, log=log,
                     rate_limit_kpa_s=getattr(cfg.env, "rate_limit_kpa_s", DEFAULT_RATE_LIMIT_KPA_S))
        if not cfg.env.user:                # a user's response is in their frame: hw/factory.py puts it on the frame
            env.response = config_response(cfg.env)
        return env
    except BaseException:
        link.close()
        raise
