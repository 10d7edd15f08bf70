"""The paper's world-model check (section VI-C): open-loop prediction of the joint angle.

Filter the posterior over a short warm-up of a held-out episode, then roll the prior forward
given the actions actually taken and compare the decoded angle with the measured one. Two
baselines on the same windows: holding the last measured angle, and a linear ARX model fitted
by least squares to the training data.

A second check looks at where the policy's tracking offset comes from (docs/results.md, Table II):
on episodes the run's own policy drives, the reward head's error against the true reward is
regressed on the angle error, which gives the angle error at which the *head's* tracking term
peaks. A policy trained in imagination settles where its head says the optimum is, so an offset
in the head shows up as the same offset in the tracking (measured beside it).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..files import atomic_write_text
from ..model import world_model as WM
from ..model.world_model import acting_fitting
from ..nn.layers import mlp_forward
from ..report.svg import Panel, Series, render
from .collect import collect_episodes
from .policy import PolicyController, policy_from_run
from .replay import Replay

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


def head_optimum(err_deg: np.ndarray, r_hat: np.ndarray, r: np.ndarray, alpha: float) -> np.ndarray:
    """Angle error (deg) per joint at which the reward head's tracking term peaks.

    The true tracking term is -sum_i (e_i / alpha)^2. If the head is that term shifted by e*_i,
    -sum_i ((e_i - e*_i) / alpha)^2 (+ terms that do not depend on e), then
    r_hat - r = c0 + sum_i (2 e*_i / alpha^2) e_i: a least-squares fit of the residual on the
    errors gives e*_i = c_i alpha^2 / 2. err_deg (N, n), r_hat and r (N,).
    """
    e = np.asarray(err_deg, np.float64)
    e = e[:, None] if e.ndim == 1 else e
    r_hat, r = np.asarray(r_hat, np.float64), np.asarray(r, np.float64)
    if not e.shape[0] == r_hat.shape[0] == r.shape[0] or e.shape[0] < e.shape[1] + 2:
        raise ValueError(f"head_optimum needs N > n + 1 matching rows, got errors {e.shape}, "
                         f"r_hat {r_hat.shape} and r {r.shape}")
    res = r_hat - r
    X = np.concatenate([np.ones((e.shape[0], 1)), e], axis=1)                 # (N, 1 + n)
    coef, *_ = np.linalg.lstsq(X, res, rcond=None)
    return coef[1:] * alpha ** 2 / 2.0                                         # (n,)


def decoded_angle_deg(agent, feat: np.ndarray) -> np.ndarray:
    """The decoder's angle (deg) per joint from model features [z; h] (..., feat) -> (..., n_joints)."""
    return mlp_forward(agent.wm["dec"], feat)[0][..., :agent.n_joints] * agent.cfg.task.angle_scale_deg


def reward_report(agent, episodes: list[dict], skip: int = 10, seed: int = 0) -> dict:
    """On `episodes` (replay format, with "target"): the tracking offset, the head's optimum, the angle code.

    Posterior states are filtered over each whole episode; the first `skip` steps are left out.
    Angles in deg, per joint: tracking_bias = mean(angle - target); head_optimum (head_optimum());
    angle_code = decoded posterior angle - measured angle (bias and RMSE); reward_rmse of the head.
    """
    cfg, d, n = agent.cfg, agent.d, agent.n_joints
    T = min(len(ep["obs"]) for ep in episodes)
    if T <= skip + n + 2:
        raise ValueError(f"episodes of {T} steps are too short for the reward check (skip {skip})")
    raw = {k: np.stack([ep[k][:T] for ep in episodes]) for k in ("obs", "action", "is_first", "reward", "tau", "tau_prev")}
    target = np.stack([ep["target"][:T, :n] for ep in episodes])                # (B, T, n)
    b = WM.prepare_batch(raw, cfg, n)
    uniform = np.random.default_rng(seed).random((b["obs"].shape[0], T, d.groups)).astype(np.float32)
    hs, zs, *_ = WM.observe_forward(agent.wm, d, b["obs"], b["action"], b["is_first"], uniform,
                                    fitting=acting_fitting(d, b["obs"].shape[0]))
    feat = np.concatenate([zs, hs], axis=-1)                                    # (B, T, feat)
    r_hat = mlp_forward(agent.wm["rew"], np.concatenate([feat, b["tau_prev"]], axis=-1))[0][..., 0]  # (B, T)
    angle = raw["obs"][..., :n]                                                 # (B, T, n)
    code = decoded_angle_deg(agent, feat) - angle
    err = (angle - target)[:, skip:].reshape(-1, n)                             # (N, n)
    r_hat, r = r_hat[:, skip:].ravel(), b["reward"][:, skip:].ravel()           # (N,)
    code = code[:, skip:].reshape(-1, n)
    opt = head_optimum(err, r_hat, r, cfg.task.alpha)
    return {"steps": int(err.shape[0]), "tracking_bias_deg": err.mean(0).tolist(), "head_optimum_deg": opt.tolist(),
            "angle_code_bias_deg": code.mean(0).tolist(), "angle_code_rmse_deg": np.sqrt((code ** 2).mean(0)).tolist(),
            "reward_rmse": float(np.sqrt(np.mean((r_hat - r) ** 2)))}


def policy_episodes(agent, cfg, n_steps: int, seed: int) -> list[dict]:
    """Episodes (replay format) that `agent`'s policy drives, acting noise on, in `cfg`'s env: reward_report's input."""
    return collect_episodes(cfg, n_steps, seed,
                            behaviour_for=lambda ep: PolicyController(agent, cfg.env.p_limit_kpa, explore=True))


def format_report(rep: dict) -> str:
    hs = sorted(rep["model"])
    lines = ["| open-loop angle RMSE [deg] | " + " | ".join(f"{k} step{'s' if k > 1 else ''}" for k in hs) + " |",
             "|---|" + "---|" * len(hs)]
    for name in ("model", "hold", "arx"):
        label = {"model": "world model (prior only)", "hold": "hold last angle", "arx": "linear ARX (least squares)"}[name]
        lines.append(f"| {label} | " + " | ".join(f"{rep[name][k]:.2f}" for k in hs) + " |")
    text = "\n".join(lines) + f"\n({rep['windows']} windows of held-out episodes)"
    if "reward" in rep:
        r = rep["reward"]
        f = lambda xs: ", ".join(f"{x:+.2f}" for x in xs)      # noqa: E731
        text += (f"\nOn {r['steps']} steps the policy drives (its acting noise on):"
                 f"\n  tracking offset, angle - target [deg]: {f(r['tracking_bias_deg'])}"
                 f"\n  reward head's optimum angle error [deg]: {f(r['head_optimum_deg'])}"
                 f"\n  posterior angle code, decoded - measured [deg]: bias {f(r['angle_code_bias_deg'])},"
                 f" RMSE {', '.join(f'{x:.2f}' for x in r['angle_code_rmse_deg'])}")
    return text


def write_svg(rep: dict, path: Path) -> Path:
    """Predicted vs actual angle over one held-out window, as a dependency-free SVG."""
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
    with the run's config; the ARX baseline is fitted to the run's own replay. `rep["reward"]` is
    reward_report() on further episodes driven by the run's policy."""
    agent, cfg = policy_from_run(Path(run_dir))
    replay = Replay(Path(run_dir) / "episodes", capacity=10**9)
    if not replay.chunks:
        raise ValueError(f"{run_dir}: no replay episodes to fit the ARX baseline on")
    test_eps = collect_episodes(cfg, test_steps, seed)
    rep = world_model_report(agent, replay.chunks, test_eps)
    rep["reward"] = reward_report(agent, policy_episodes(agent, cfg, test_steps, seed + 1))
    write_svg(rep, Path(run_dir) / "world_model_open_loop.svg")
    return rep
