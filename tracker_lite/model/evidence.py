"""Where the residual acts: real episodes' evidence that it beats its PID on target windows like this one.

The residual is learnt in the world model, and on some kinds of target it loses to its PID on the plant
although it wins in the model (the finger's fast sines, 1.3-3.2x in its own model: docs/results.md, the
residual). So after training, the run drives a set of selection trajectories (task/typed.py,
`selection_trajectories`: the typed set's kinds with other shapes than the test's) twice, on the plant it
trained on: with the PID alone and with the residual. For every step it keeps what the actor saw, the
window q = phi(tau_t) / envelope (model/actor_critic.py), and the paired advantage

    adv_t = mean_{s = t+1 .. t+W} (e_pid(s) - e_res(s)),      e(s) = (angle_s - target_s)^2  [deg^2]

(the residual's command at t reaches the joint over the next W periods). At deployment the residual's mean
is multiplied by the gate of its window q:

    neighbours: the evidence windows within RADIUS max(|q|, Q_FLOOR) of q (Euclidean); s = sum_k adv_k / sum_k |adv_k|  in [-1, 1]
    gate = clip((s - S_OFF) / (S_FULL - S_OFF), 0, 1),  0 with fewer than MIN_NEIGHBOURS

so the residual acts fully where the windows like this one saw it win by a clear net share, not at all
where it lost or where no real episode looked like this one; there the command is the PID's, bit for bit.
An empty evidence (no windows) is the PID everywhere.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

W = 5              # periods over which a command's effect on the error is counted (0.5 s at 10 Hz)
RADIUS = 0.3      # a window's neighbours: evidence windows within RADIUS x max(|q|, Q_FLOOR) of it
Q_FLOOR = 0.3     # (relative: a large jump and a larger one are alike; envelope units)
MIN_NEIGHBOURS = 2 # fewer than this, and no real episode looked like this window: the residual is off
S_OFF = 0.1        # net share of the neighbours' advantage at or below which the residual is off
S_FULL = 0.3       # ... and at or above which it is fully on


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


def gate(q: np.ndarray, ev: Evidence | None) -> np.ndarray:
    """(N,) in [0, 1] for windows q (N, D); all ones without evidence (the residual acts wherever the envelope
    lets it), all zeros for an empty one."""
    q = np.asarray(q, np.float32)
    if ev is None:
        return np.ones(q.shape[0], np.float32)
    M = ev.advantage.size
    if M == 0:
        return np.zeros(q.shape[0], np.float32)
    d2 = (np.sum(q * q, axis=1)[:, None] + np.sum(ev.windows * ev.windows, axis=1)[None, :]
          - 2.0 * q @ ev.windows.T)                                                    # (N, M)
    r = RADIUS * np.maximum(np.sqrt(np.sum(q * q, axis=1)), Q_FLOOR)                   # (N,)
    near = d2 <= (r * r)[:, None]                                                      # (N, M)
    net = near @ ev.advantage                                                          # (N,)
    gross = near @ np.abs(ev.advantage)
    share = net / np.maximum(gross, 1e-12)
    g = np.clip((share - S_OFF) / (S_FULL - S_OFF), 0.0, 1.0)
    return np.where(near.sum(axis=1) >= MIN_NEIGHBOURS, g, 0.0).astype(np.float32)
