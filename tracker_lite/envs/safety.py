"""The host's safety duties (docs/protocol.md section 4), wrapped around any env, simulator included.

`SafetyWrapper(env)` has the env's API and adds, on every step:
- the action is checked for finiteness and shape, clamped to [0, p_limit_kpa] per muscle, and
  gated against the hard angle range (`safe_range(env)`: the env's `safe_range_deg`, from the
  user's calibration on a rig, else its target range `angle_range_deg` widened by 10 deg,
  since a tracking controller may overshoot a target at the edge): near an edge, scaled by the
  angular velocity and the plant's lag, the range gate (range_gate.py) lowers the pushing muscle
  and raises its antagonist so the joint stops a margin inside (`gate=`: the plant's parameters,
  range_gate.for_preset; by default the simulator's preset, a rig's from its caller);
- then each muscle's command moves at most `rate_limit_kpa_s` x period from the previous one
  (row F2: the pressure, and so the joint, may not change faster than that);
- the observation is checked for finiteness, for the angle leaving the hard range, and for
  plausibility (`plausibility.SensorCheck`: a frozen, jumping or stale angle reading).

On a safe-state trigger (anything the inner env reports as `SafeStateError` - telemetry
stopped, serial exception, write timeout, a burst of bad frames, a new boot_id, a fault bit,
a NACK - a non-finite action or observation, or any exception raised inside `step`) the
wrapper VENTs (the inner env's `vent()` if it has one), prints one clear message, latches,
and **returns** `truncated=True` with `info["safe_state"]` (a short reason tag) and
`info["safe_state_message"]`. Returning instead of raising lets an ordinary
`while not (terminated or truncated)` loop end the episode and keep (save) what it
collected. The returned observation is the last valid one. While latched, `step` and
`reset` raise `SafeStateError`: the wrapper never re-arms by itself; the operator calls
`acknowledge()` (after which the next `reset()` arms again).

Exceptions outside `step` (in the policy, the learner hand-off, the caller's own code) and
Ctrl-C are covered by using the wrapper as a context manager: `with SafetyWrapper(env) as env:`
vents on any exception, including KeyboardInterrupt, and re-raises it, and vents on a clean
exit too. `close()` vents and closes the inner env.
"""
from __future__ import annotations

import signal
import sys
import threading
import traceback
from typing import Any, Callable

import numpy as np

from . import range_gate

from .plausibility import Response, SensorCheck, sim_response


class SafeStateError(RuntimeError):
    """The rig is (being) put in the safe state; `reason` is a short tag, str() says what happened."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason
        self.message = message


SAFE_MARGIN_DEG = 10.0  # hard range = target range widened by this, unless the env gives one
# Commanded-pressure slew, per muscle: the slowest pressure supply of muscle_sim.md 5 (R_max 2 MPa/s)
# still follows it, so the measured pressure tracks the command; 0 -> 300 kPa takes two periods.
DEFAULT_RATE_LIMIT_KPA_S = 2000.0


def safe_range(env) -> tuple[float, float]:
    """The hard angle range of `env`: its `safe_range_deg` (rig, calibration) or `angle_range_deg` +- 10 deg."""
    rng = getattr(env, "safe_range_deg", None)
    if rng is not None:
        return float(rng[0]), float(rng[1])
    lo, hi = env.angle_range_deg
    return float(lo) - SAFE_MARGIN_DEG, float(hi) + SAFE_MARGIN_DEG


def joint_response(env, p_limit_kpa: float) -> Response | None:
    """The env's calibrated joint response (`env.response`, a user's, set by hw/factory.py), else the simulator's
    statics (`env.sim`) and its reading's noise, else None (plausibility's cautious generic response)."""
    given = getattr(env, "response", None)
    if isinstance(given, Response):
        return given
    sim = getattr(env, "sim", None)
    if sim is not None and hasattr(sim, "equilibrium") and getattr(env, "zero_offset_deg", 0.0) == 0.0:
        try:
            return sim_response(sim, p_limit_kpa, noise_deg=sim_noise_deg(env))
        except (RuntimeError, ValueError):
            return None
    return None


def sim_noise_deg(env) -> float:
    """The white noise (deg) of a simulator's angle reading: its sensor's, 0 with the noise off, NaN if unknown."""
    sensors = getattr(env, "sensors", None)
    params = getattr(getattr(env, "sim", None), "params", None)
    if sensors is None or params is None:
        return float("nan")
    return float(params.sensor.noise_deg) if getattr(sensors, "noise", False) else 0.0


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


class SafetyWrapper:
    """Clamp, gate and supervise `env`; vents and latches on every safe-state trigger."""

    def __init__(self, env, *, p_limit_kpa: float | None = None,
                 angle_range_deg: tuple[float, float] | None = None,
                 rate_limit_kpa_s=None, log: Callable[[str], None] | None = None,
                 gate: range_gate.GateParams | None = None):
        self.env = env
        self.n = int(env.n_joints)
        self.m = int(env.n_muscles)
        limit = float(env.p_limit_kpa if p_limit_kpa is None else p_limit_kpa)
        if not np.isfinite(limit) or limit <= 0:
            raise ValueError(f"p_limit_kpa={limit!r}: must be finite and > 0")
        self.p_limit = np.minimum(np.full(self.m, limit), float(env.p_limit_kpa))   # (m,) never above env's
        lo, hi = angle_range_deg if angle_range_deg is not None else safe_range(env)
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise ValueError(f"angle_range_deg=({lo}, {hi}): must be finite with lo < hi")
        self.lo, self.hi = float(lo), float(hi)
        rate = rate_limit_kpa_s if rate_limit_kpa_s is not None else getattr(env, "rate_limit_kpa_s", None)
        rate = np.broadcast_to(np.asarray(DEFAULT_RATE_LIMIT_KPA_S if rate is None else rate, np.float64), (self.m,))
        if not (np.all(np.isfinite(rate)) and np.all(rate > 0)):
            raise ValueError(f"rate_limit_kpa_s={rate_limit_kpa_s!r}: must be finite and > 0 per muscle")
        self.rate_limit_kpa_s = rate.copy()                                          # (m,)
        self.max_step_kpa = rate * float(getattr(env, "period_s", 0.1))           # (m,) per step
        self.sensor = SensorCheck(self.n, self.m, float(getattr(env, "period_s", 0.1)),
                                  joint_response(env, float(self.p_limit.min())), (self.lo, self.hi))
        self.log = log or _stderr
        self.latched: SafeStateError | None = None
        self.counters = {"clamped": 0, "rom_gated": 0, "rate_limited": 0, "safe_states": 0}
        self.gate = range_gate.for_env(env) if gate is None else gate    # the plant's fitted lag and deceleration
        self.events: list[tuple[str, str]] = []                 # (reason, message) of every trigger
        self._obs: np.ndarray | None = None
        self._last_cmd = np.zeros(self.m)

    def __getattr__(self, name: str) -> Any:                  # n_joints, spaces, period_s, ...
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    @property
    def p_limit_kpa(self) -> float:
        return float(self.p_limit.min())

    @property
    def safe_range_deg(self) -> tuple[float, float]:
        return (self.lo, self.hi)

    # ------------------------------------------------------------------ safe state
    def vent(self) -> None:
        """Best-effort VENT through the inner env (no-op for envs without one)."""
        vent = getattr(self.env, "vent", None)
        if vent is not None:
            try:
                vent()
            except Exception as e:  # noqa: BLE001 - venting must not raise; the firmware watchdog backs it up
                self.log(f"safety: VENT could not be sent ({e}); the device watchdog vents on its own")

    def trip(self, reason: str, message: str) -> SafeStateError:
        """Vent, print, latch; return the latched error."""
        self.vent()
        err = SafeStateError(reason, message)
        if self.latched is None:
            self.latched = err
        self.counters["safe_states"] += 1
        self.events.append((reason, message))
        self.log(f"SAFE STATE ({reason}): {message}. Muscles vented; the episode was stopped and "
                 f"its data kept. Re-arming needs the operator.")
        return err

    def acknowledge(self) -> None:
        """The operator has looked at the fault: allow the next reset() to arm again."""
        recover = getattr(self.env, "recover", None)
        if recover is not None:
            recover()
        self.latched = None

    def _check_latched(self) -> None:
        if self.latched is not None:
            raise SafeStateError(self.latched.reason,
                                 f"the rig is in the safe state since: {self.latched.message}. "
                                 f"The operator must acknowledge() before it is armed again")

    # ------------------------------------------------------------------ env API
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Reset (and, on a rig, ARM) the inner env; raises SafeStateError while latched."""
        self._check_latched()
        try:
            obs, info = self.env.reset(seed=seed, options=options)
        except SafeStateError as e:
            raise self.trip(e.reason, e.message) from None
        except Exception as e:
            raise self.trip("exception", f"reset failed: {e!r}") from e
        obs = np.asarray(obs, dtype=np.float64)
        if not np.all(np.isfinite(obs)):
            raise self.trip("non_finite_observation", f"reset returned a non-finite observation {obs}")
        self._obs, self._last_cmd = obs, np.zeros(self.m)
        self.sensor.reset(obs, (info or {}).get("t_s"))
        return obs, info

    def safe_action(self, action) -> np.ndarray:
        """Clamp `action` (m,) kPa to [0, p_limit] and gate it against the angle range."""
        a = np.asarray(action, dtype=np.float64).reshape(self.m)     # (m,)
        p = np.clip(a, 0.0, self.p_limit)
        if np.any(p != a):
            self.counters["clamped"] += 1
        if self._obs is not None and self.n == 1 and self.m == 2:
            p = self._rom_gate(p)
        return self._rate_limit(p)

    def _rate_limit(self, p: np.ndarray) -> np.ndarray:
        """Each muscle within max_step_kpa of its previous command (0 after reset)."""
        q = np.clip(p, self._last_cmd - self.max_step_kpa, self._last_cmd + self.max_step_kpa)
        q = np.clip(q, 0.0, self.p_limit)
        if np.any(q != p):
            self.counters["rate_limited"] += 1
        return q

    def _rom_gate(self, p: np.ndarray) -> np.ndarray:
        """Near an edge, scaled by speed and the plant's lag, brake: pushing muscle down, antagonist up (range_gate)."""
        q, changed = range_gate.brake(self._obs[0], self._obs[1], p, self.lo, self.hi, self.p_limit, self.gate,
                                      self._obs[2:4])
        if changed:
            self.counters["rom_gated"] += 1
        return q

    def step(self, action):
        """Checked step; on a trigger returns (last obs, 0.0, False, True, info with "safe_state")."""
        self._check_latched()
        if self._obs is None:
            raise RuntimeError("SafetyWrapper.step called before reset()")
        try:
            raw = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as e:
            return self._tripped("bad_action", f"the policy's action {action!r} is not numeric ({e})")
        if raw.size != self.m:
            return self._tripped("bad_action", f"the action has shape {raw.shape}, expected ({self.m},)")
        if not np.all(np.isfinite(raw)):
            return self._tripped("non_finite_action", f"the policy output a non-finite action {raw.ravel()}")
        p = self.safe_action(raw)
        try:
            obs, reward, terminated, truncated, info = self.env.step(p)
        except SafeStateError as e:
            return self._tripped(e.reason, e.message)
        except Exception as e:  # noqa: BLE001 - any exception in the control loop is a trigger
            tb = traceback.format_exception_only(type(e), e)[-1].strip()
            return self._tripped("exception", f"exception in the control loop: {tb}")
        self._last_cmd = p
        obs = np.asarray(obs, dtype=np.float64)
        if not np.all(np.isfinite(obs)):
            return self._tripped("non_finite_observation", f"the env returned a non-finite observation {obs}")
        angle = obs[:self.n]
        if np.any(angle < self.lo) or np.any(angle > self.hi):     # first: the range is what a reading risks
            self._obs = obs
            info = dict(info)
            r = self._tripped("angle_out_of_range", f"joint angle {angle} deg left the safe range "
                                                     f"[{self.lo:g}, {self.hi:g}] deg")
            return obs, r[1], r[2], r[3], {**info, **r[4]}
        implausible = self.sensor.check(obs, (info or {}).get("t_s"))
        if implausible is not None:
            return self._tripped(*implausible)
        self._obs = obs
        info = dict(info)
        info["action_applied_kpa"] = p
        return obs, reward, terminated, truncated, info

    def _tripped(self, reason: str, message: str):
        err = self.trip(reason, message)
        obs = self._obs.copy() if self._obs is not None else np.zeros(2 * self.n + self.m)
        info = {"safe_state": err.reason, "safe_state_message": err.message,
                "action_applied_kpa": np.zeros(self.m), "true_angle_deg": np.full(self.n, np.nan)}
        return obs, 0.0, False, True, info

    def close(self) -> None:
        """VENT and close the inner env."""
        try:
            self.vent()
        finally:
            self.env.close()

    def __enter__(self) -> "SafetyWrapper":
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        if exc_type is not None and not issubclass(exc_type, SafeStateError):
            what = "Ctrl-C" if issubclass(exc_type, KeyboardInterrupt) else f"{exc_type.__name__}: {exc}"
            self.trip("interrupted" if issubclass(exc_type, KeyboardInterrupt) else "exception",
                      f"{what} in the control loop")
        self.close()
        return False


def sigterm_as_interrupt() -> None:
    """Make SIGTERM (systemd stop, kill) raise KeyboardInterrupt so the wrapper vents; main thread only."""
    if threading.current_thread() is not threading.main_thread():
        return

    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGTERM, handler)
