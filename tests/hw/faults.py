"""The safe-state triggers of docs/protocol.md section 4, each run against the emulator over a pty.

Every scenario arms a fresh emulated rig through `SafetyWrapper(RigEnv)`, drives it with a
constant policy, injects one fault at step `AT`, and records what happened: the safe-state
reason, the message, whether the device ended vented, how many transitions the caller kept,
and the time from injection to the safe state. tests/hw/test_safe_states.py asserts on these
outcomes; `python -m tests.fault_report` prints them as a table. Test code: nothing in tracker_lite imports it.
"""
from __future__ import annotations

import errno
import os
import struct
import time
import zlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

from tracker_lite.config import make_config
from tracker_lite.envs.safety import SafeStateError, SafetyWrapper
from tracker_lite.hw import protocol as P
from tracker_lite.hw.emulator import Emulator, ToyPlant
from tracker_lite.hw.rig_env import open_rig_env

AT = 5          # step at which the fault is injected


def _frame(mtype: int = P.TELEM, payload: bytes | None = None, ver: int = P.VERSION, crc_xor: int = 0,
           seq: int = 1) -> bytes:
    """A delimited frame built by hand (so it can break one rule at a time); default: a valid TELEM."""
    payload = payload if payload is not None else struct.pack("<IBHHhHH", 1, 1, 0, 0, 0, 0, 0)
    body = struct.pack("<BBH", ver, mtype, seq) + payload
    return P.cobs_encode(body + struct.pack("<I", (zlib.crc32(body) ^ crc_xor) & 0xFFFFFFFF)) + b"\x00"


GOOD_FRAME = _frame()
# One frame per drop rule of docs/protocol.md section 2, device -> host, for n = 1, m = 2.
BAD_FRAMES = {
    "crc": _frame(crc_xor=1),
    "cobs": b"\x05\x01\x02\x00",                                   # COBS code runs past the end
    "oversize": P.cobs_encode(struct.pack("<BBH", 1, 2, 0) + b"\x01" * 70) + b"\x00",
    "undersize": P.cobs_encode(b"\x01\x02\x03") + b"\x00",
    "version": _frame(ver=P.VERSION + 1),
    "type": _frame(mtype=0x7F, payload=b""),
    "length": _frame(payload=b"\x01\x02\x03"),
}
STEPS = 30      # steps of a scenario without a safe state
ACTION = np.array([100.0, 20.0])


@dataclass
class Outcome:
    name: str
    reason: str | None            # safe_state tag, None if the loop ran to the end
    message: str
    vented: bool | None           # device vented and disarmed at the end (None: device gone)
    kept: int                     # transitions the caller kept
    ms_to_safe: float | None      # injection -> safe state, host wall time
    dropped: int                  # frames the host dropped


def fill_output(path: str, quiet_s: float = 0.03) -> int:
    """Fill the host->device pty buffer from a second fd until it stays full for `quiet_s`."""
    fd = os.open(path, os.O_WRONLY | os.O_NOCTTY | os.O_NONBLOCK)
    total, full_since = 0, None
    try:
        while full_since is None or time.monotonic() - full_since < quiet_s:
            try:
                total += os.write(fd, b"\x00" * 4096)
                full_since = None
            except OSError as e:
                if e.errno not in (errno.EAGAIN, errno.EWOULDBLOCK):
                    raise
                full_since = full_since or time.monotonic()
                time.sleep(0.002)
        return total
    finally:
        os.close(fd)


class _Policy:
    """Constant pressures; can misbehave at step AT (NaN, exception, Ctrl-C)."""

    def __init__(self, kind: str = "ok"):
        self.kind = kind

    def __call__(self, k: int, obs: np.ndarray) -> np.ndarray:
        if k == AT and self.kind == "nan":
            return np.array([np.nan, 20.0])
        if k == AT and self.kind == "raise":
            raise ZeroDivisionError("policy bug (injected)")
        if k == AT and self.kind == "ctrl_c":
            raise KeyboardInterrupt
        return ACTION


def _inject(name: str, emu: Emulator) -> Callable[[], None] | None:
    return {
        "telemetry stops": lambda: emu.set_silent(True),
        "device vanishes (pty closed)": emu.vanish,
        "write timeout (device not reading)": lambda: (emu.set_reading(False), fill_output(emu.path)),
        "burst of bad frames": lambda: emu.write_raw(b"\x05\x01\x02\x03\x04\x00" * 12),
        "new boot_id (device reset)": emu.reboot,
        "fault bit in TELEM": lambda: emu.inject(P.F_ANGLE_SENSOR),
    }.get(name)


SCENARIOS: dict[str, dict] = {
    # name: emulator kwargs, policy kind, expected reason (None: no safe state)
    "telemetry stops": dict(expect="telemetry_stopped"),
    "device vanishes (pty closed)": dict(expect="link_down"),
    # at speed 1 the device watchdog (300 ms) is far slower than the host's write timeout (50 ms)
    "write timeout (device not reading)": dict(expect="write_timeout", speed=1.0),
    "burst of bad frames": dict(expect="bad_frames"),
    "new boot_id (device reset)": dict(expect="device_reset"),
    "fault bit in TELEM": dict(expect="fault"),
    "non-finite action": dict(policy="nan", expect="non_finite_action"),
    "exception in the control loop": dict(policy="raise", expect="exception"),
    "Ctrl-C (KeyboardInterrupt)": dict(policy="ctrl_c", expect="interrupted"),
    "--fault stall (device stops reading)": dict(emu=dict(fault="stall", fault_after_s=0.5), expect="fault"),
    "--fault silent (device stops sending)": dict(emu=dict(fault="silent", fault_after_s=0.5),
                                                  expect="telemetry_stopped"),
    "--fault reset": dict(emu=dict(fault="reset", fault_after_s=0.5), expect="device_reset"),
    "--fault bitflip (5% of frames)": dict(emu=dict(fault="bitflip"), expect=None),
    "--fault garbage (boot-log junk, 0x00 runs)": dict(emu=dict(fault="garbage"), expect=None),
}


def run_scenario(name: str, *, speed: float = 5.0, seed: int = 0, log=None) -> Outcome:
    """Run one scenario of SCENARIOS on a fresh emulator; always cleans up."""
    spec = SCENARIOS[name]
    speed = spec.get("speed", speed)
    lines: list[str] = []
    log = log or lines.append
    cfg = make_config()
    emu = Emulator(ToyPlant(), speed=speed, seed=seed, **spec.get("emu", {})).start()
    env = None
    kept, t_inject, t_safe, reason, message = [], None, None, None, ""
    try:
        env = open_rig_env(emu.path, cfg, log=log)
        policy, inject = _Policy(spec.get("policy", "ok")), _inject(name, emu)
        try:
            with SafetyWrapper(env, log=log) as safe:
                obs, _ = safe.reset()
                for k in range(STEPS):
                    if k == AT:
                        t_inject = time.perf_counter()
                        if inject is not None:
                            inject()
                    a = policy(k, obs)
                    obs, _, _, truncated, info = safe.step(a)
                    kept.append((obs, a, truncated))
                    if truncated:
                        reason, message = info["safe_state"], info["safe_state_message"]
                        t_safe = time.perf_counter()
                        break
        except (KeyboardInterrupt, ZeroDivisionError, SafeStateError):
            t_safe = time.perf_counter()
            reason, message = safe.events[0] if safe.events else ("?", "")
        if t_safe is None and safe.events:
            reason, message = safe.events[0]
        dropped = env.link.decoder.dropped
    finally:
        if env is not None:
            env.link.close()
        time.sleep(0.5 / speed)      # let the last VENT (or the watchdog) act in device time
        vented = None if emu.master is None else not emu.snapshot()["armed"]
        emu.close()
    ms = None if t_safe is None or t_inject is None else (t_safe - t_inject) * 1000.0
    return Outcome(name, reason, message, vented, len(kept), ms, dropped)
