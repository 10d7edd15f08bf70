"""Is the angle reading believable? Checks the host runs on every observation (R9, row F4).

A sensor can fail without saying so: an IMU or encoder that freezes keeps reporting its last
value, a loose connector or a wrapped counter jumps, a stalled sensor task resends an old
sample. The range protection trusts the reading, so each of these must end in the safe state:

- frozen: over the last `FROZEN_WINDOW` periods, or 2, 3 times that, or the last `FROZEN_LONG`
  (a controller that winds up slowly against a frozen reading: the sooner the faster it winds), the measured pressure difference (flexor minus
  extensor) spread over more than `FROZEN_DP_KPA` while the angle stayed within
  `FROZEN_EPS_DEG`. 120 kPa is above the two muscles' dead-zones together (each pulls only
  above about 37 kPa, muscle_sim.md 2.3), so a real joint moves; even pinned at a hard stop the
  stop's stiffness lets it move more than 0.02 deg (two LSBs of the wire);
- jump: the angle moved more than `MAX_JUMP_DEG` in one period. Under the default rate limit,
  flipping the muscles between (300, 0) and (0, 300) kPa every few periods, the simulator's
  finger preset moved at most 33 deg in a period and the manipulator preset 70 deg (its whole
  range: the link is light); 80 deg is beyond both, so only a sensor can do it (a wrapped
  counter, a loose connector);
- stale: the reading's time stamp (`info["t_s"]`) did not advance since the previous step.
"""
from __future__ import annotations

from collections import deque

import numpy as np

FROZEN_WINDOW = 10          # periods
FROZEN_LONG = 50            # periods
FROZEN_DP_KPA = 120.0
FROZEN_EPS_DEG = 0.02
MAX_JUMP_DEG = 80.0         # per period


class SensorCheck:
    """Feed every observation [angle (n), velocity (n), pressure (m)] with its time stamp."""

    def __init__(self, n: int, m: int):
        self.n, self.m = n, m
        self._angles: deque = deque(maxlen=FROZEN_LONG + 1)        # (n,) each
        self._dp: deque = deque(maxlen=FROZEN_LONG + 1)            # pressure difference, kPa
        self._t: float | None = None

    def reset(self, obs: np.ndarray, t_s: float | None = None) -> None:
        self._angles.clear()
        self._dp.clear()
        self._t = None
        self._push(obs, t_s)

    def _push(self, obs: np.ndarray, t_s: float | None) -> None:
        p = obs[2 * self.n:]                                       # (m,)
        self._angles.append(np.array(obs[:self.n], dtype=np.float64))
        self._dp.append(float(p[0] - p[1]) if self.m >= 2 else float(p[0]))
        self._t = None if t_s is None else float(t_s)

    def check(self, obs: np.ndarray, t_s: float | None = None) -> tuple[str, str] | None:
        """(reason, message) if the new reading is implausible, else None; then remembers it."""
        angle = np.asarray(obs[:self.n], dtype=np.float64)        # (n,)
        if t_s is not None and self._t is not None and not float(t_s) > self._t:
            return ("sensor_stale", f"the sensor reading stopped updating: its time stamp stayed at "
                                    f"{self._t:.3f} s; check the sensor and its cable")
        if self._angles:
            jump = np.abs(angle - self._angles[-1])
            if np.any(jump > MAX_JUMP_DEG):
                return ("sensor_jump", f"the angle jumped {float(jump.max()):.1f} deg in one period "
                                       f"({self._angles[-1]} -> {angle} deg), more than the {MAX_JUMP_DEG:g} deg "
                                       f"the finger can move; check the angle sensor")
        self._push(obs, t_s)
        for w in (FROZEN_WINDOW, 2 * FROZEN_WINDOW, 3 * FROZEN_WINDOW, FROZEN_LONG):
            if len(self._angles) <= w:
                break
            a = np.stack(list(self._angles)[-(w + 1):])                # (w+1, n)
            dp = list(self._dp)[-(w + 1):]
            spread_a = float((a.max(axis=0) - a.min(axis=0)).max())
            spread_p = max(dp) - min(dp)
            if spread_a <= FROZEN_EPS_DEG and spread_p > FROZEN_DP_KPA:
                return ("sensor_frozen", f"the angle sensor looks frozen at {angle} deg: it moved "
                                         f"{spread_a:.3f} deg over {w} periods while the pressure "
                                         f"difference changed by {spread_p:.0f} kPa; check the angle sensor")
        return None
