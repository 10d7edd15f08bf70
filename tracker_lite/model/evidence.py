"""Where the residual acts: real episodes' evidence that it beats its PID on targets like this one.

The residual is learnt in the world model, and on some kinds of target it loses to its PID on the plant
although it wins in the model (the finger's fast sines, 1.3-3.2x in its own model: docs/results.md, the
residual). So after training, the run drives a set of selection trajectories (task/typed.py,
`selection_trajectories`: the typed set's kinds with other shapes than the test's) twice, on the plant it
trained on: with the PID alone and with the residual. For every step whose target moves it keeps what the
actor saw, the window q = phi(tau_t) / envelope (model/actor_critic.py), and the paired advantage

    adv_t = mean_{s = t+1 .. t+W} (e_pid(s) - e_res(s)),      e(s) = (angle_s - target_s)^2  [deg^2]

(the residual's command at t reaches the joint over the next W periods). A window's neighbours are the evidence
windows within RADIUS max(|q|, Q_FLOOR) of it; it is known with MIN_NEIGHBOURS of them, and then gives their
mean advantage `net` and mean |advantage| `gross`.

The decision is the movement's, not the window's, and it is made before the movement starts: a window of
0.3 s is a phase of a movement (one phase of a sine looks like a ramp), and a residual switched on in some phases
and off in others is worse than both (the finger's fast sines 1.12x the PID with a per-window gate, and pf's
fast human-like target 4.08 against the PID's 3.50 and the residual's 3.12 with a gate pooled over 2 s). The
targets are known ahead (a trajectory file), so the whole trajectory's moving windows are weighed together,

    share = sum_known net / sum_known gross,   gate = clip((share - S_OFF) / (S_FULL - S_OFF), 0, 1),

0 when fewer than KNOWN_SHARE of its moving windows are known, and the residual's mean is multiplied by that one
gate for the whole trajectory: on where movements like this one, window by window, saw it win by a clear net
share; off where they saw it lose and where no real episode looked like them; there the command is the PID's,
bit for bit. An empty evidence (no windows) is the PID everywhere, and so is a policy with evidence that is
never told its trajectory (run/policy.py, PolicyController.begin_trajectory).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .actor_critic import feedforward_features
from .world_model import preprocess_tau

W = 5              # periods over which a command's effect on the error is counted (0.5 s at 10 Hz)
RADIUS = 0.3      # a window's neighbours: evidence windows within RADIUS x max(|q|, Q_FLOOR) of it
Q_FLOOR = 0.3     # (relative: a large jump and a larger one are alike; envelope units)
MIN_NEIGHBOURS = 2 # fewer than this, and no real episode looked like this window: the residual is off
S_OFF = 0.1        # net share of the trajectory's advantage at or below which the residual is off
S_FULL = 0.3       # ... and at or above which it is fully on
KNOWN_SHARE = 0.5  # a trajectory fewer of whose moving windows than this have neighbours is new: the PID
STILL = 1e-6       # |q| below this: a still target, where the residual is exactly 0 and there is no evidence


@dataclass
class Evidence:
    windows: np.ndarray      # (M, D) q = phi(tau) / envelope of each evidence step
    advantage: np.ndarray    # (M,) deg^2, the PID's error minus the residual's over the next W steps

    def __post_init__(self) -> None:
        self.windows = np.asarray(self.windows, np.float32)
        self.advantage = np.asarray(self.advantage, np.float32)
        if self.windows.ndim != 2 or self.advantage.shape != (self.windows.shape[0],):
            raise ValueError(f"residual evidence: windows {self.windows.shape} and advantages {self.advantage.shape} "
                             "must be (M, D) and (M,)")
        if not (np.all(np.isfinite(self.windows)) and np.all(np.isfinite(self.advantage))):
            raise ValueError("residual evidence: windows and advantages must be finite")

    def flat(self) -> dict[str, np.ndarray]:
        """The snapshot's keys (ff/...)."""
        return {"ff/evidence_windows": self.windows.copy(), "ff/evidence_advantage": self.advantage.copy()}


def from_tree(ff: dict, dim: int) -> Evidence | None:
    """A snapshot's evidence (its `ff` subtree), None when it has none; `dim` is the window's size (tau)."""
    if "evidence_advantage" not in ff and "evidence_windows" not in ff:
        return None
    adv = np.asarray(ff.get("evidence_advantage", np.zeros(0)))
    win = np.asarray(ff.get("evidence_windows", np.zeros((0, dim))))
    if adv.ndim != 1 or win.shape != (adv.size, dim):
        raise ValueError(f"snapshot ff/evidence: windows {win.shape} and advantages {adv.shape} must be (M, {dim}) "
                         "and (M,)")
    return Evidence(win, adv)


def paired_advantage(err_pid: np.ndarray, err_res: np.ndarray) -> np.ndarray:
    """(T-1,) adv_t for t = 0 .. T-2 from per-step squared errors (T,) of the same trajectory (row 0 unscored).

    The mean runs over the steps t+1 .. t+W that exist (fewer near the end)."""
    d = np.asarray(err_pid, np.float64)[1:] - np.asarray(err_res, np.float64)[1:]      # (T-1,) steps 1 .. T-1
    c = np.concatenate([[0.0], np.cumsum(d)])
    t = np.arange(d.size)
    hi = np.minimum(t + W, d.size)
    return (c[hi] - c[t]) / (hi - t)


def neighbours(q: np.ndarray, ev: Evidence) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For windows q (N, D): (net (N,), gross (N,), known (N,) bool), the mean advantage and mean |advantage| of each
    window's neighbours in `ev`, and whether it has MIN_NEIGHBOURS of them."""
    q = np.asarray(q, np.float32)
    if ev.advantage.size == 0:
        z = np.zeros(q.shape[0], np.float32)
        return z, z, np.zeros(q.shape[0], bool)
    d2 = (np.sum(q * q, axis=1)[:, None] + np.sum(ev.windows * ev.windows, axis=1)[None, :]
          - 2.0 * q @ ev.windows.T)                                                    # (N, M)
    r = RADIUS * np.maximum(np.sqrt(np.sum(q * q, axis=1)), Q_FLOOR)                   # (N,)
    near = (d2 <= (r * r)[:, None]).astype(np.float32)                                # (N, M)
    count = near.sum(axis=1)
    c = np.maximum(count, 1.0)
    return (near @ ev.advantage) / c, (near @ np.abs(ev.advantage)) / c, count >= MIN_NEIGHBOURS


def moving(q: np.ndarray) -> np.ndarray:
    """(N,) bool: the window's target moves (phi != 0), where the residual can act at all."""
    return np.sqrt(np.sum(np.asarray(q, np.float32) ** 2, axis=1)) > STILL


def windows(taus: np.ndarray, cfg, envelope: np.ndarray, n_joints: int = 1) -> np.ndarray:
    """(T, D) q = phi(tau) / envelope of raw taus (T, D), as the residual's actor sees them (model/actor_critic.py)."""
    t = preprocess_tau(np.asarray(taus, np.float32), cfg, n_joints)
    return (feedforward_features(t, n_joints) / envelope).astype(np.float32)


def trajectory_gate(q: np.ndarray, ev: Evidence | None) -> float:
    """The one gate in [0, 1] of a trajectory whose windows are q (T, D): 1 without evidence."""
    if ev is None:
        return 1.0
    q = np.asarray(q, np.float32)[moving(q)]
    if q.shape[0] == 0 or ev.advantage.size == 0:
        return 0.0
    net, gross, known = neighbours(q, ev)
    if known.mean() < KNOWN_SHARE:
        return 0.0
    share = float(net[known].sum() / max(float(gross[known].sum()), 1e-12))
    return float(np.clip((share - S_OFF) / (S_FULL - S_OFF), 0.0, 1.0))
