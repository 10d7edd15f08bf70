"""The paper's world-model check (section VI-C): open-loop prediction of the joint angle.

Filter the posterior over a short warm-up of a held-out episode, then roll the prior forward
given the actions actually taken and compare the decoded angle with the measured one. Two
baselines on the same windows: holding the last measured angle, and a linear ARX model fitted
by least squares to the training data.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from . import world_model as WM

HORIZONS = (1, 10, 50)


def windows(episodes: list[dict], warmup: int, horizon: int, stride: int) -> list[tuple[int, int]]:
    """(episode index, start) pairs where start-warmup .. start+horizon lie inside the episode."""
    out = []
    for i, ep in enumerate(episodes):
        T = len(ep["obs"])
        for s in range(warmup, T - horizon, stride):
            out.append((i, s))
    return out


def model_rollouts(agent, episodes: list[dict], wins: list[tuple[int, int]], warmup: int, horizon: int) -> np.ndarray:
    """Predicted angle (deg) for each window: (W, horizon, n); prediction k is of o_{start+k+1}."""
    cfg, d, n = agent.cfg, agent.d, agent.n_joints
    obs = np.stack([episodes[i]["obs"][s - warmup:s + 1] for i, s in wins])            # (W, warmup+1, obs)
    tau = np.stack([episodes[i]["tau"][s - warmup:s + 1] for i, s in wins])
    act = np.stack([episodes[i]["action"][s - warmup:s + horizon + 1] for i, s in wins])  # a_{t-1} convention
    W = len(wins)
    h, z = WM.initial_state(W, d)
    o, _ = WM.model_inputs(obs, tau, cfg, n)
    first = np.zeros(W, bool)
    for t in range(warmup + 1):                                                        # filter up to o_start
        first[:] = t == 0
        h, z = WM.obs_step(agent.wm, d, h, z, act[:, t], o[:, t], first, None)
    future = act[:, warmup + 1:warmup + 1 + horizon]                                   # a_start .. a_{start+H-1}
    pred = WM.open_loop(agent.wm, d, h, z, future)                                     # (W, H, obs)
    return pred[..., :n] * cfg.task.angle_scale_deg


def hold_rollouts(episodes, wins, horizon: int, n: int = 1) -> np.ndarray:
    """Baseline: the last measured angle held for the whole horizon."""
    return np.stack([np.repeat(episodes[i]["obs"][s, None, :n], horizon, axis=0) for i, s in wins])


class ARX:
    """theta_{t+1} = sum_i a_i theta_{t-i} + sum_j b_j . p_{t-j} + c, fitted by least squares."""

    def __init__(self, na: int = 3, nb: int = 3, n: int = 1) -> None:
        self.na, self.nb, self.n = na, nb, n
        self.coef: np.ndarray | None = None

    def _row(self, theta_hist: np.ndarray, p_hist: np.ndarray) -> np.ndarray:
        return np.concatenate([theta_hist[::-1].ravel(), p_hist[::-1].ravel(), [1.0]])

    def fit(self, episodes: list[dict], p_limit: float) -> "ARX":
        X, Y = [], []
        k = max(self.na, self.nb)
        for ep in episodes:
            th = ep["obs"][:, :self.n].astype(np.float64)
            p = (ep["action"].astype(np.float64) + 1) * 0.5 * p_limit                  # commanded kPa; action[t] = a_{t-1}
            for t in range(k - 1, len(th) - 1):
                X.append(self._row(th[t - self.na + 1:t + 1], p[t - self.nb + 2:t + 2]))
                Y.append(th[t + 1])
        self.coef, *_ = np.linalg.lstsq(np.asarray(X), np.asarray(Y), rcond=None)
        self.p_limit = p_limit
        return self

    def rollouts(self, episodes, wins, horizon: int) -> np.ndarray:
        out = np.empty((len(wins), horizon, self.n))
        for w, (i, s) in enumerate(wins):
            ep = episodes[i]
            th = list(ep["obs"][s - self.na + 1:s + 1, :self.n].astype(np.float64))
            p = (ep["action"].astype(np.float64) + 1) * 0.5 * self.p_limit
            for k in range(horizon):
                t = s + k
                row = self._row(np.asarray(th[-self.na:]), p[t - self.nb + 2:t + 2])
                th.append(row @ self.coef)
                out[w, k] = th[-1]
        return out


def rmse_at(pred: np.ndarray, episodes, wins, horizons=HORIZONS, n: int = 1) -> dict[int, float]:
    """Angle RMSE (deg) of the k-step-ahead prediction for each horizon k."""
    truth = np.stack([episodes[i]["obs"][s + 1:s + 1 + pred.shape[1], :n] for i, s in wins])
    return {k: float(np.sqrt(np.mean((pred[:, k - 1] - truth[:, k - 1]) ** 2))) for k in horizons if k <= pred.shape[1]}


def world_model_report(agent, train_eps: list[dict], test_eps: list[dict], warmup: int = 10,
                       horizon: int = 50, stride: int = 10) -> dict:
    """Open-loop angle RMSE at 1/10/50 steps for the model, hold-last and ARX on held-out episodes."""
    wins = windows(test_eps, warmup, horizon, stride)
    if not wins:
        raise ValueError(f"held-out episodes are too short for warm-up {warmup} + horizon {horizon}")
    model = model_rollouts(agent, test_eps, wins, warmup, horizon)
    hold = hold_rollouts(test_eps, wins, horizon, agent.n_joints)
    arx = ARX(n=agent.n_joints).fit(train_eps, agent.cfg.env.p_limit_kpa).rollouts(test_eps, wins, horizon)
    return {"windows": len(wins), "model": rmse_at(model, test_eps, wins), "hold": rmse_at(hold, test_eps, wins),
            "arx": rmse_at(arx, test_eps, wins), "example": {"truth": test_eps[wins[0][0]]["obs"][:, 0].tolist(),
                                                             "start": wins[0][1], "model": model[0, :, 0].tolist(),
                                                             "arx": arx[0, :, 0].tolist()}}


def format_report(rep: dict) -> str:
    hs = sorted(rep["model"])
    lines = ["| open-loop angle RMSE [deg] | " + " | ".join(f"{k} step{'s' if k > 1 else ''}" for k in hs) + " |",
             "|---|" + "---|" * len(hs)]
    for name in ("model", "hold", "arx"):
        label = {"model": "world model (prior only)", "hold": "hold last angle", "arx": "linear ARX (least squares)"}[name]
        lines.append(f"| {label} | " + " | ".join(f"{rep[name][k]:.2f}" for k in hs) + " |")
    return "\n".join(lines) + f"\n({rep['windows']} windows of held-out episodes)"


def write_svg(rep: dict, path: Path) -> Path:
    """Predicted vs actual angle over one held-out window, as a dependency-free SVG."""
    from ..files import atomic_write_text
    from ..report.svg import Panel, Series, render
    ex = rep["example"]
    s, H = ex["start"], len(ex["model"])
    t = 0.1 * np.arange(1, H + 1)
    truth = np.asarray(ex["truth"][s + 1:s + 1 + H])
    panel = Panel("joint angle", "angle [deg]", [Series("measured", t, truth), Series("world model", t, np.asarray(ex["model"])),
                                                 Series("ARX", t, np.asarray(ex["arx"]), dash="4 3")])
    rm = rep["model"]
    caption = "open-loop RMSE " + ", ".join(f"{k} steps: {v:.2f} deg" for k, v in sorted(rm.items()))
    return atomic_write_text(path, render([panel], "World model: open-loop prediction (prior only, actual actions)",
                                          caption, xlabel="time after the last observation [s]"))


def check_run(run_dir: Path, seed: int = 1234, test_steps: int = 2000) -> dict:
    """The world-model check of a trained run: held-out episodes collected fresh on the simulator
    with the run's config; the ARX baseline is fitted to the run's own replay."""
    from ..run.collect import collect_episodes
    from ..run.policy import policy_from_run
    from ..run.replay import Replay
    agent, cfg = policy_from_run(Path(run_dir))
    replay = Replay(Path(run_dir) / "episodes", capacity=10**9)
    if not replay.chunks:
        raise ValueError(f"{run_dir}: no replay episodes to fit the ARX baseline on")
    test_eps = collect_episodes(cfg, test_steps, seed)
    rep = world_model_report(agent, replay.chunks, test_eps)
    write_svg(rep, Path(run_dir) / "world_model_open_loop.svg")
    return rep
