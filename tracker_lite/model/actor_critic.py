"""Tracker's actor-critic, trained in imagination through the frozen world model.

Index convention (one table, tested on a hand-computed example in tests/model):

    k        0      1      2     ...   H-1     H
    state    s_0    s_1    s_2         s_{H-1} s_H       s_0 = a posterior state of the batch
    tau      tau_0  tau_1  tau_2       ...     tau_H     tau_k = targets of imagined steps k+1..k+l
    action   a_0    a_1    ...         a_{H-1}           a_k ~ pi(. | sg s_k, tau_k)
    reward          r_1    r_2   ...           r_H       r_{k+1} = rew(s_{k+1}, tau_k)  (tau_k = "tau_{t-1}" of s_{k+1})
                                                     (ac.reward_source "decoded": the paper's reward of
                                                     dec(s_{k+1}) against tau_k's first target)
    value    v_0    v_1    ...                 v_H       v_k = slow_critic(s_k, tau_k)

    R_H = v_H;  R_k = r_{k+1} + gamma * ((1 - lambda) * v_{k+1} + lambda * R_{k+1}),  k = H-1 .. 0
    weights w_k = gamma^k (stop-gradient)

    critic loss  = mean_{n,k<H} w_k * 1/2 (critic(sg s_k, tau_k) - sg R_k)^2
    actor loss   = -mean_{n,k<H} w_k * (R_k + eta * H[pi(. | s_k, tau_k)])

The actor's gradient is the dynamics gradient (DreamerV2 for continuous actions): from R_k
back through rewards and slow-critic values, the straight-through prior samples, the GRU and
the reparameterised actions into the actor. World-model and critic parameters are not
updated by the actor loss.

The residual controller (ac.controller "tracker+pid") changes only what an action is. A `base`
(the tuned PID's step, passed in by run/ so that model/ imports nothing above it) runs on the
decoded observation o_k = dec(s_k) and tau_k with its state (integral, derivative filter, last
angle) carried from step to step; the actor's sample x_k in [-1, 1] is a residual on it:

    r_k   = residual_kpa (x_k,flexor - x_k,extensor) / 2                                  [kPa of effort]
    cmd_k = split(clip(u(dec(s_k), tau_k; state_k) + r_k))       u: the PID's effort, split: its two pressures
    a_k   = cmd_k / p_scale * 2 - 1          (the replay's action: what the world model learns from)

The residual is an effort, added where the PID's own output is, before its split into the two
muscles' pressures: it cannot change the co-contraction the PID was tuned with. As a pressure per
muscle it co-contracted (+40 / +32 kPa on the simulator) in every variant tried, stiffening the joint
against the model's errors and losing precision on the plant (docs/results.md, the residual).

The residual's actor is a feedforward on the target's motion: it sees phi(tau_k), the window with each
target angle taken from its first (velocities as they are), not the model state, and its mean is taken
relative to its mean at phi = 0:  x_k = mean(phi(tau_k)) - mean(0) in raw units, before the squash.
Feedback is the PID's: it holds, removes offsets and sees the joint; the actor adds the anticipation a
feedback law cannot have. A target that holds still gets exactly the PID, wherever it holds. Seeing
the model state, the residual learnt to exploit the model's errors: it beat the PID in imagination by
a third and lost to it on the plant, most on holds (docs/results.md, the residual).

A residual learnt from one kind of target does not carry over to faster or larger ones: trained on
the manipulator's random moves it beat the PID on them (0.86x) and lost on fast sines and staircases,
in its own model as on the plant. So it is gated to the envelope of its training targets (`ff_gate`:
full where every |phi| entry is within the largest the training windows hold, fading linearly to 0 at
FF_FADE times it): outside what it learnt, the command is the PID's. Imagination runs along the
replay's own targets (model/agent.py, targets_along), so the gate is 1 there. Inside the envelope it can
still lose on the plant where it wins in its model (the finger's fast sines), so the deployed residual is
also gated by real episodes' evidence (model/evidence.py, gathered by run/select.py after training).

The gradient reaches the actor through x_k, and through the PID's inputs: the decoded angle of
every s_k (k >= 1) and the state the PID carries, back into earlier actions.

Its reward keeps the paper's tracking terms of dec(s_{k+1}) but charges the effort to the residual,

    r_{k+1} = -((theta - theta_hat) / alpha)^2 - I / beta - sum_i (10 r_k,i / gamma)^2,

not to the pressure: the PID's co-contraction is the user's tuned choice for precision, and charged for
it the actor learns to undo it (it cut both muscles to near 0 kPa and lost 10x the PID's MSE on the
simulator: docs/results.md, the residual). At x = 0 the reward is the PID's tracking reward.

It imagines with the residual's mean, the deployed action, not a sample: with sampled residuals the
actor co-contracted (+69 / +41 kPa on the simulator) where stiffness damps its own noise, which the
deterministic deployment never has; the samples explore when collecting. And its gradient comes from
the rewards of the horizon only: the values still bootstrap R_k, but as
constants. Through the critic's gradient by the state the actor drove both residuals to their bound
within 2,000 updates, to imagined rewards worse than x = 0's (the critic, fitted on the actor's own
states, rated them higher); the rewards alone put x = 0 near the optimum of a constant residual
(docs/results.md, the residual). Tracking is a short-horizon task: ac.residual_horizon = 15 steps
(1.5 s) see a feedforward's consequences, and fit in a replay window after the PID's warm-up.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..config import Config
from ..nn import distributions as D
from ..nn.layers import GradSink, mlp_backward, mlp_forward, mlp_init
from .pace import point
from ..task.reward import KPA_TO_WIRE
from ..task.tau import tau_scale
from .world_model import (Dims, decoded_reward_backward, decoded_reward_forward, prior_sample_backward,
                          prior_sample_forward, raw_obs, transition_backward, transition_forward)


def init_actor(rng: np.random.Generator, d: Dims, cfg: Config) -> dict:
    """Actor MLP -> [mean_raw (m), std_raw (m)]: on [z; h; tau], or for the residual on phi(tau) (tau).

    For the residual controller the mean's output weights start at zero: the untrained mean residual
    is exactly 0 (tanh(0) = 0, and a truncated normal centred in [-1, 1] has mean 0), so before any
    update the deployed controller is the PID, bit for bit.
    """
    residual = cfg.ac.controller == "tracker+pid"
    p = mlp_init(rng, d.tau if residual else d.feat + d.tau, cfg.ac.hidden, cfg.ac.layers, 2 * d.act)
    if residual:
        p["out"]["w"][:, :d.act] = 0.0
        p["out"]["b"][:d.act] = 0.0
    return p


def feedforward_features(taus: np.ndarray, n: int) -> np.ndarray:
    """phi(tau) (..., D) from normalised tau (..., D): every target angle minus the window's first, velocities as
    they are. A target that holds still gives phi = 0, wherever it holds."""
    x = np.array(taus, copy=True)
    v = x.reshape(x.shape[:-1] + (-1, 2, n))                           # (..., l, [angle|vel], n), a view of x
    v[..., 1:, 0, :] -= v[..., :1, 0, :]
    v[..., 0, 0, :] = 0.0
    return x


FF_FADE = 1.5      # the residual fades linearly from full at its envelope's edge to 0 at FF_FADE times it


def ff_envelope(taus: np.ndarray, n: int) -> np.ndarray:
    """(D,) the residual's envelope: the largest |phi| of each entry over the training targets' windows (..., D)."""
    phi = np.abs(feedforward_features(taus, n)).reshape(-1, taus.shape[-1])
    return np.maximum(phi.max(axis=0), 1e-6).astype(np.float32)        # the first angle's entry is always 0


def ff_gate(phi: np.ndarray, envelope: np.ndarray) -> np.ndarray:
    """(N,) in [0, 1]: 1 for a target window inside the envelope, 0 beyond FF_FADE times it on any entry."""
    s = np.max(np.abs(phi) / envelope, axis=-1)
    return np.clip((FF_FADE - s) / (FF_FADE - 1.0), 0.0, 1.0).astype(phi.dtype)


def actor_forward(actor: dict, cfg: Config, n: int, feat: np.ndarray, tau: np.ndarray,
                  envelope: np.ndarray | None = None, gate: np.ndarray | None = None):
    """The actor's raw output (N, 2m) for states feat (N, feat) and normalised tau (N, tau); returns (raw, cache).

    The residual's actor is a feedforward on the target's motion (module docstring): it sees phi(tau) only, its
    mean is taken relative to phi = 0's, so that it is exactly 0 wherever the target holds still, and it is
    gated to the envelope of the targets it was trained on (`ff_gate`; envelope (tau,), required for it) and, when
    deployed, by `gate` (N,): where real episodes saw it beat its PID (model/evidence.py, trajectory_gate).
    """
    if cfg.ac.controller != "tracker+pid":
        return mlp_forward(actor, np.concatenate([feat, tau], axis=-1))
    if envelope is None:
        raise ValueError("the residual's actor acts inside the envelope of its training targets: pass envelope=")
    N = tau.shape[0]
    phi = feedforward_features(tau, n)                                 # (N, tau)
    raw, c = mlp_forward(actor, np.concatenate([phi, np.zeros((1, tau.shape[-1]), tau.dtype)], axis=0))  # (N+1, 2m)
    m = raw.shape[-1] // 2                                             # the last row is phi = 0's
    g = ff_gate(phi, envelope)[:, None]                                # (N, 1)
    if gate is not None:
        g = g * gate[:, None]
    out = raw[:N].copy()
    out[:, :m] -= raw[N, :m]
    out[:, :m] *= g
    return out, (c, m, g)


def actor_forward_backward(actor: dict, cfg: Config, cache, draw: np.ndarray, sink: GradSink) -> None:
    """Accumulate into `sink` the actor's gradient for dL/draw (N, 2m) of `actor_forward`."""
    if cfg.ac.controller != "tracker+pid":
        mlp_backward(actor, cache, draw, need_dx=False, sink=sink)
        return
    c, m, g = cache
    dx = np.zeros((draw.shape[0] + 1, draw.shape[1]), draw.dtype)     # (N+1, 2m)
    dx[:-1] = draw
    dx[:-1, :m] *= g
    dx[-1, :m] = -dx[:-1, :m].sum(axis=0)
    mlp_backward(actor, c, dx, need_dx=False, sink=sink)


def init_critic(rng: np.random.Generator, d: Dims, cfg: Config) -> dict:
    """Critic MLP on [z; h; tau] -> value."""
    return mlp_init(rng, d.feat + d.tau, cfg.ac.hidden, cfg.ac.layers, 1)


def _discount_matrix(H: int, decay: float, dtype) -> np.ndarray:
    """(H, H) upper-triangular M[k, j] = decay^(j - k) for j >= k: the lambda-return recursion as one matmul."""
    k = np.arange(H)
    e = k[None, :] - k[:, None]                                      # j - k
    return np.where(e >= 0, decay ** np.maximum(e, 0), 0.0).astype(dtype)


def lambda_returns(rewards: np.ndarray, values: np.ndarray, discount: float, lam: float) -> np.ndarray:
    """R_k for k = 0..H-1 from rewards r_{k+1} (N, H) and values v_k (N, H+1); see the module table.

    Unrolled, R_k = sum_{j >= k} (gamma lambda)^(j-k) a_j + (gamma lambda)^(H-k) v_H with
    a_j = r_{j+1} + gamma (1 - lambda) v_{j+1}: one matmul instead of H passes of the recursion.
    """
    N, H = rewards.shape
    assert values.shape == (N, H + 1), f"values must be (N, H+1) = {(N, H + 1)}, got {values.shape}"
    decay = discount * lam
    a = values[:, 1:] * (discount * (1 - lam))
    a += rewards                                                     # (N, H)
    R = np.matmul(a, _discount_matrix(H, decay, a.dtype).T)
    R += values[:, H:] * (decay ** (H - np.arange(H))).astype(a.dtype)
    return R


def lambda_returns_backward(dR: np.ndarray, discount: float, lam: float):
    """Given dL/dR_k (N, H) (direct terms), return (dr (N, H), dv (N, H+1))."""
    N, H = dR.shape
    decay = discount * lam
    G = np.matmul(dR, _discount_matrix(H, decay, dR.dtype))         # dL/da_j = sum_{k <= j} decay^(j-k) dR_k
    dv = np.zeros((N, H + 1), dR.dtype)
    dv[:, 1:] = discount * (1 - lam) * G
    dv[:, H] += decay * G[:, H - 1]                                  # R_H = v_H
    return G, dv


@dataclass
class Imagined:
    """What one imagined rollout produced (all (N, H[+1], ...))."""

    feats: np.ndarray      # (N, H+1, feat)
    taus: np.ndarray       # (N, H+1, tau)
    rewards: np.ndarray    # (N, H)    r_{k+1}
    values: np.ndarray     # (N, H+1)  slow critic v_k
    returns: np.ndarray    # (N, H)    R_k
    weights: np.ndarray    # (H,)      gamma^k
    entropy: np.ndarray    # (N, H)
    actions: np.ndarray    # (N, H, act)   the applied a_k (with a base: the PID's command with the residual)
    residuals: np.ndarray | None = None   # (N, H, n) kPa, the residual effort r_k (with a base)


@dataclass
class PIDBase:
    """The residual controller's base in imagination: the tuned PID, and its state at the start states.

    pid is a control.pid.PIDLaw, duck-typed (model/ imports nothing above it): effort_step(state, obs_raw,
    tau_raw) -> (u (N, n) kPa, state, cache), effort_step_backward(cache, du, dstate, obs_dim) -> (dobs_raw,
    dstate), effort_limits() -> (lo, hi) (n,), split(u) -> (pressures (N, m), cache), split_backward(cache, dp) -> du.
    state0 holds the start states' PID state, (N, ...) per key.
    """

    pid: object
    state0: dict
    residual_kpa: float
    p_scale: float         # the action's pressure scale (cfg.env.p_limit_kpa): a = p / p_scale * 2 - 1
    envelope: np.ndarray   # (tau,) the residual's envelope (ff_envelope of the training targets)


def residual_effort(x: np.ndarray, residual_kpa: float) -> np.ndarray:
    """The actor's output x (..., m) in [-1, 1] -> the residual effort (..., n) kPa: R (x_flexor - x_extensor) / 2."""
    return residual_kpa * 0.5 * (x[..., 0::2] - x[..., 1::2])


def imagine_forward(wm: dict, d: Dims, actor: dict, slow_critic: dict, cfg: Config,
                    h0: np.ndarray, z0: np.ndarray, taus: np.ndarray, noise: np.ndarray, uniform: np.ndarray,
                    fitting: np.ndarray | None = None, base: PIDBase | None = None):
    """Roll the prior H steps with actions from the actor; returns (Imagined, cache).

    h0 (N, deter), z0 (N, stoch) start states; taus (N, H+1, tau) normalised; noise (N, H, act)
    for the actor's reparameterised samples; uniform (N, H, G) for the prior samples; fitting (N, 1)
    the start states' fitting input c (model/fitting.py), held over the horizon, None without it;
    base: the residual controller's PID (see the module docstring), None for the paper's actor.
    """
    N = h0.shape[0]
    H = noise.shape[1]
    assert taus.shape == (N, H + 1, d.tau), f"taus must be {(N, H + 1, d.tau)}, got {taus.shape}"
    assert uniform.shape == (N, H, d.groups), f"uniform must be {(N, H, d.groups)}, got {uniform.shape}"
    feats = np.empty((N, H + 1, d.feat), h0.dtype)
    actions = np.empty((N, H, d.act), h0.dtype)
    residuals = None if base is None else np.empty((N, H, (d.obs - d.act) // 2))   # (N, H, n) kPa of effort
    n = (d.obs - d.act) // 2
    if base is not None:
        tau_raw = taus * tau_scale(cfg.task, n)                        # (N, H+1, tau) deg, deg/s
        pid_state = base.state0
    h, z = h0, z0
    np.concatenate([z, h], axis=-1, out=feats[:, 0])
    steps = []
    for k in range(H):
        point()                                                        # the learner steps aside here if the control thread acts
        raw, c_act = actor_forward(actor, cfg, n, feats[:, k], taus[:, k],   # sg(s_k): no grad to s_k
                                   None if base is None else base.envelope)
        if base is None:
            a, c_dist = D.actor_dist_forward(raw, noise[:, k])
        else:                                                          # the residual's mean: what is deployed
            a, c_dist = D.actor_mean_forward(raw)
        if base is not None:                                           # a is the residual; the PID acts on dec(s_k)
            o, c_dec = mlp_forward(wm["dec"], feats[:, k])                                   # (N, obs) normalised
            u, pid_state, c_pid = base.pid.effort_step(pid_state, raw_obs(o, cfg, n), tau_raw[:, k])   # (N, n)
            residuals[:, k] = residual_effort(a, base.residual_kpa)
            lo, hi = base.pid.effort_limits()
            u = u + residuals[:, k]
            free = (u > lo) & (u < hi)                                 # (N, n): the clamp passes the gradient
            p, c_split = base.pid.split(np.clip(u, lo, hi))                                 # (N, m) kPa
            a = (p * (2.0 / base.p_scale) - 1.0).astype(h0.dtype)
            c_dist = (c_dist, c_dec, c_pid, free, c_split)
        h, c_tr = transition_forward(wm, h, z, a, fitting, d.gated_action)
        z, _, c_pr = prior_sample_forward(wm, h, uniform[:, k], d)
        np.concatenate([z, h], axis=-1, out=feats[:, k + 1])
        actions[:, k] = a
        steps.append((c_act, c_dist, c_tr, c_pr))
    point()
    if cfg.ac.reward_source == "decoded":                              # the paper's formula on the decoded o_{k+1}
        rewards, c_rew = decoded_reward_forward(wm, d, cfg, feats[:, 1:], taus[:, :H], effort=base is None)  # (N, H)
        if base is not None:                                           # the residual pays the effort (docstring)
            w = (KPA_TO_WIRE / cfg.task.gamma) ** 2
            rewards -= (w * np.sum(residuals ** 2, axis=-1)).astype(rewards.dtype)
    else:
        r, c_rew = mlp_forward(wm["rew"], np.concatenate([feats[:, 1:], taus[:, :H]], axis=-1))  # (N, H, 1)
        rewards = r[..., 0]
    point()
    v, c_val = mlp_forward(slow_critic, np.concatenate([feats, taus], axis=-1))              # (N, H+1, 1)
    dists = [s[1] if base is None else s[1][0] for s in steps]
    ent, c_ent = D.actor_entropy_of(D.stack_steps(dists, axis=1))      # (N, H), from the samples' statistics
    values = v[..., 0]
    returns = lambda_returns(rewards, values, cfg.ac.discount, cfg.ac.lam)
    weights = (cfg.ac.discount ** np.arange(H)).astype(h0.dtype)
    img = Imagined(feats, taus, rewards, values, returns, weights, ent, actions, residuals)
    return img, (steps, c_rew, c_val, c_ent, base)


def actor_loss(img: Imagined, cfg: Config) -> float:
    """-mean_{n,k} w_k (R_k + eta * entropy_k)."""
    return float(-np.mean(img.weights * (img.returns + cfg.ac.entropy * img.entropy)))


def actor_backward(wm: dict, d: Dims, actor: dict, slow_critic: dict, cfg: Config, img: Imagined, cache) -> dict:
    """Dynamics-gradient of `actor_loss` with respect to the actor's parameters only."""
    steps, c_rew, c_val, c_ent, base = cache
    N, H = img.returns.shape
    scale = -img.weights / (N * H)                                     # (H,) dL/dR_k and dL/dent_k / eta
    dR = np.broadcast_to(scale, (N, H)).astype(img.returns.dtype)
    dr, dv = lambda_returns_backward(dR, cfg.ac.discount, cfg.ac.lam)
    if cfg.ac.reward_source == "decoded":
        dfr = decoded_reward_backward(wm, c_rew, dr)                              # (N, H, feat)
    else:
        dfr, _ = mlp_backward(wm["rew"], c_rew, dr[..., None], need_grads=False)  # (N, H, feat+tau)
    point()
    if base is None:
        dfv, _ = mlp_backward(slow_critic, c_val, dv[..., None], need_grads=False)    # (N, H+1, feat+tau)
        dfeat = dfv[..., :d.feat].copy()
    else:                                                              # the residual: no gradient through the values
        dfeat = np.zeros((N, H + 1, d.feat), dfr.dtype)
    dfeat[:, 1:] += dfr[..., :d.feat]
    draw_ent = D.actor_entropy_backward(c_ent, cfg.ac.entropy * dR)    # (N, H, 2m)
    sink = GradSink()                                                  # the actor's grads, formed after the loop
    dh_next = np.zeros((N, d.deter), dfeat.dtype)
    dz_next = np.zeros((N, d.stoch), dfeat.dtype)
    d_pid = None                                                       # dL/d(the PID's state after step k)
    for k in range(H - 1, -1, -1):                                     # back through s_{k+1} = f(s_k, a_k)
        point()
        c_act, c_dist, c_tr, c_pr = steps[k]
        dz = dfeat[:, k + 1, :d.stoch] + dz_next
        dh = dfeat[:, k + 1, d.stoch:] + dh_next
        dh += prior_sample_backward(wm, c_pr, dz, d, None)
        dh_next, dz_next, da = transition_backward(wm, c_tr, dh, None, d.stoch, d.act)
        if base is not None:                                           # a_k = split(clip(u(dec(s_k)) + r_k)) / scale
            c_dist, c_dec, c_pid, free, c_split = c_dist
            du = np.where(free, base.pid.split_backward(c_split, da * (2.0 / base.p_scale)), 0.0)   # (N, n)
            if k > 0:                                                  # s_0 and the PID's start state are data
                dobs, d_pid = base.pid.effort_step_backward(c_pid, du, d_pid, d.obs)
                do = dobs * raw_obs(np.ones(d.obs), cfg, (d.obs - d.act) // 2)   # raw = o * scale
                dfd, _ = mlp_backward(wm["dec"], c_dec, do.astype(dfeat.dtype), need_grads=False)
                dz_next += dfd[:, :d.stoch]
                dh_next += dfd[:, d.stoch:]
            w = (KPA_TO_WIRE / cfg.task.gamma) ** 2                    # r_{k+1} -= w |residual_k|^2
            dres = du - 2.0 * w * dr[:, k, None] * img.residuals[:, k]  # (N, n)
            dx = np.empty(da.shape)
            dx[:, 0::2] = 0.5 * base.residual_kpa * dres
            dx[:, 1::2] = -0.5 * base.residual_kpa * dres
            draw = D.actor_mean_backward(c_dist, dx)
        else:
            draw = D.actor_dist_backward(c_dist, da)
        draw += draw_ent[:, k]
        actor_forward_backward(actor, cfg, c_act, draw, sink)
    return sink.grads(actor)


def critic_loss_and_grads(critic: dict, img: Imagined):
    """Regress critic(sg s_k, tau_k) to sg R_k for k < H, weighted by w_k; returns (loss, grads)."""
    N, H = img.returns.shape
    x = np.concatenate([img.feats[:, :H], img.taus[:, :H]], axis=-1)  # (N, H, feat+tau)
    point()
    v, c = mlp_forward(critic, x)
    point()
    err = v[..., 0] - img.returns                                     # (N, H)
    loss = float(np.mean(img.weights * 0.5 * err ** 2))
    dv = (img.weights * err / (N * H))[..., None].astype(v.dtype)
    _, grads = mlp_backward(critic, c, dv, need_dx=False)
    return loss, grads
