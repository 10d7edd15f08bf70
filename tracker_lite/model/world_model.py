"""Tracker's world model: DreamerV2's RSSM with a trajectory-conditioned reward predictor.

Pure NumPy maths over parameter dicts; forward caches everything the hand-written backward
needs, and the whole loss is checked against finite differences in the tests.

Per step t of a (B, T) batch (replay convention, see `tracker_lite.run.replay`):

    e_t      = enc(o_t)                                  encoder MLP, then ELU
    x_t      = ELU(W_in [z_{t-1}; a_{t-1} (; c (; c a_{t-1}))])   a_{t-1} is replay's action[t]; c the fitting input
    h_t      = GRU(x_t, h_{t-1})                          DreamerV2's layer-norm GRU
    prior_t  = prior(h_t)            p(z_t | h_t)         logits (G, K)
    post_t   = post([h_t; e_t])      q(z_t | h_t, e_t)
    z_t      ~ q  (one-hot, straight-through)
    o^_t     = dec([z_t; h_t])
    r^_t     = rew([z_t; h_t; tau_{t-1}])                 Tracker: tau_{t-1} = targets of t .. t+l-1

is_first_t resets (h, z, a) to zero before the step. No discount head: the task has no
terminal states, and a time limit is not a terminal.

The fitting input c (finetune.fitting_input; absent by default: model/fitting.py) is 1 on the
sequences of this fitting and when acting, 0 on an earlier fitting's; with a gated action
(finetune.fitting_gain) c * a_{t-1} is an input too.

Loss (mean over B*T): KL balancing with free nats + s_o * 1/2 |o - o^|^2 + s_r * 1/2 (r - r^)^2.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from ..config import Config
from ..task import reward as task_reward
from ..task.tau import normalise_tau
from ..nn import distributions as D
from ..nn.gru import gru_backward, gru_forward, gru_init
from ..nn.layers import (GradSink, dense_backward, dense_forward, dense_init, elu_backward, elu_forward,
                         mlp_backward, mlp_forward, mlp_init)
from ..nn.tree import tree_add_, zeros_like
from .pace import point


@dataclass(frozen=True)
class Dims:
    """Sizes of every part; `obs` = 2n + m, `act` = m, `tau` = 2 l n; `fitting`: the transition has the
    fitting input c; `gated_action`: also c * a_{t-1} (model/fitting.py)."""

    obs: int
    act: int
    tau: int
    deter: int
    groups: int
    classes: int
    hidden: int
    layers: int
    fitting: bool = False
    gated_action: bool = False

    @property
    def stoch(self) -> int:
        return self.groups * self.classes

    @property
    def feat(self) -> int:
        return self.stoch + self.deter

    @property
    def n_in(self) -> int:
        """Inputs of the transition's first layer: [z; a (; c (; c a))]."""
        return self.stoch + self.act + int(self.fitting) + (self.act if self.gated_action else 0)

    @staticmethod
    def from_config(cfg: Config, n_joints: int = 1, n_muscles: int = 2) -> "Dims":
        """Tracker: heads conditioned on tau. Ablation (condition_on_tau False): tau is part of the observation."""
        m = cfg.model
        n_tau = 2 * cfg.task.lookahead * n_joints
        obs, tau = (2 * n_joints + n_muscles, n_tau) if m.condition_on_tau else (2 * n_joints + n_muscles + n_tau, 0)
        return Dims(obs=obs, act=n_muscles, tau=tau,
                    deter=m.deter, groups=m.stoch_groups, classes=m.stoch_classes,
                    hidden=m.hidden, layers=m.layers, fitting=cfg.finetune.fitting_input,
                    gated_action=cfg.finetune.fitting_input and cfg.finetune.fitting_gain)


# ----------------------------------------------------------------------------- preprocessing

def preprocess_obs(obs: np.ndarray, cfg: Config, n_joints: int = 1) -> np.ndarray:
    """Raw [angle_deg (n), vel_dps (n), pressure_kpa (m)] -> normalised float32 (same for acting and training)."""
    obs = np.asarray(obs, dtype=np.float32)
    return obs / _obs_scale(cfg.task.angle_scale_deg, cfg.task.velocity_scale_dps, cfg.env.p_limit_kpa,
                            n_joints, obs.shape[-1] - 2 * n_joints)


def raw_obs(obs: np.ndarray, cfg: Config, n_joints: int = 1) -> np.ndarray:
    """The inverse of `preprocess_obs`: normalised (..., 2n + m) -> raw angle_deg, vel_dps, pressure_kpa, float64."""
    obs = np.asarray(obs, dtype=np.float64)
    return obs * _obs_scale(cfg.task.angle_scale_deg, cfg.task.velocity_scale_dps, cfg.env.p_limit_kpa,
                            n_joints, obs.shape[-1] - 2 * n_joints)


@functools.lru_cache(maxsize=32)
def _obs_scale(angle: float, velocity: float, p_limit: float, n: int, m: int) -> np.ndarray:
    """(2n + m,) float32 divisors of the observation, made once per setting (every control step uses them)."""
    out = np.array([angle] * n + [velocity] * n + [p_limit] * m, np.float32)
    out.flags.writeable = False
    return out


def preprocess_tau(tau: np.ndarray, cfg: Config, n_joints: int = 1) -> np.ndarray:
    """Raw tau (..., 2 l n) -> normalised float32, the same scales as the observation."""
    return normalise_tau(tau, cfg.task)


# ----------------------------------------------------------------------------- parameters

def init_params(rng: np.random.Generator, d: Dims) -> dict:
    """All world-model parameters as one tree (one Adam)."""
    return {
        "enc": mlp_init(rng, d.obs, d.hidden, max(d.layers - 1, 0), d.hidden),
        "img_in": dense_init(rng, d.n_in, d.hidden),
        "gru": gru_init(rng, d.hidden, d.deter),
        "prior": mlp_init(rng, d.deter, d.hidden, 1, d.stoch),
        "post": mlp_init(rng, d.deter + d.hidden, d.hidden, 1, d.stoch),
        "dec": mlp_init(rng, d.feat, d.hidden, d.layers, d.obs),
        "rew": mlp_init(rng, d.feat + d.tau, d.hidden, d.layers, 1),
    }


def initial_state(batch: int, d: Dims, dtype=np.float32) -> tuple[np.ndarray, np.ndarray]:
    """Zero (h, z): (B, deter), (B, stoch)."""
    return np.zeros((batch, d.deter), dtype), np.zeros((batch, d.stoch), dtype)


# ----------------------------------------------------------------------------- transition

def transition_forward(p: dict, h_prev: np.ndarray, z_prev: np.ndarray, a: np.ndarray,
                       fitting: np.ndarray | None = None, gated_action: bool = False):
    """h_t = GRU(ELU(W_in [z_{t-1}; a_{t-1} (; c (; c a_{t-1}))]), h_{t-1}); (B, deter).

    fitting: c (B, 1), or None (no fitting input); gated_action (Dims.gated_action): c * a_{t-1},
    this fitting's own action weights, is an input too.
    """
    parts = [z_prev, a] if fitting is None else [z_prev, a, fitting]
    gate = None
    if fitting is not None and gated_action:
        gate = fitting                                                           # (B, 1)
        parts.append(gate * a)                                                   # (B, act)
    u, c_in = dense_forward(p["img_in"], np.concatenate(parts, axis=-1))        # (B, hidden)
    x, c_elu = elu_forward(u)
    h, c_gru = gru_forward(p["gru"], x, h_prev)
    return h, (c_in, c_elu, c_gru, gate)


def transition_backward(p: dict, cache, dh: np.ndarray, grads: dict | None, stoch: int, act: int,
                        sink: GradSink | None = None):
    """Back through the GRU and input layer; returns (dh_prev, dz_prev, da), accumulates into grads
    (or hands the layers' inputs and output gradients to `sink`, to form the grads after a loop)."""
    c_in, c_elu, c_gru, gate = cache
    need = grads is not None and sink is None
    dx, dh_prev, g_gru = gru_backward(p["gru"], c_gru, dh, need_grads=need, sink=sink)
    du = elu_backward(c_elu, dx)
    dza, g_in = dense_backward(p["img_in"], c_in, du, need_grads=need, sink=sink)
    if need:
        tree_add_(grads["gru"], g_gru)
        tree_add_(grads["img_in"], g_in)
    da = dza[..., stoch:stoch + act]
    if gate is not None:                                                         # the gated action's rows
        da = da + gate * dza[..., -act:]
    return dh_prev, dza[..., :stoch], da                                         # (the fitting input gets no gradient)


def onehot_mode(logits: np.ndarray) -> np.ndarray:
    """The most likely class of each group as a one-hot (..., G, K)."""
    out = np.zeros_like(logits)
    np.put_along_axis(out, logits.argmax(-1)[..., None], 1.0, axis=-1)
    return out


def prior_sample_forward(p: dict, h: np.ndarray, uniform: np.ndarray, d: Dims):
    """z ~ p(z | h) with straight-through gradients; returns z (B, stoch), logits (B, G, K), cache."""
    logits, c_mlp = mlp_forward(p["prior"], h)
    logits = logits.reshape(-1, d.groups, d.classes)
    z, _, c_st = D.onehot_sample_forward(logits, uniform)
    return z.reshape(-1, d.stoch), logits, (c_mlp, c_st)


def prior_sample_backward(p: dict, cache, dz: np.ndarray, d: Dims, grads: dict | None):
    """Back through the straight-through sample and the prior MLP; returns dh."""
    c_mlp, c_st = cache
    dlogits = D.onehot_sample_backward(c_st, dz.reshape(-1, d.groups, d.classes))
    dh, g = mlp_backward(p["prior"], c_mlp, dlogits.reshape(-1, d.stoch), need_grads=grads is not None)
    if grads is not None:
        tree_add_(grads["prior"], g)
    return dh


# ----------------------------------------------------------------------------- observe (filtering)

def _check(name: str, x: np.ndarray, shape: tuple) -> None:
    if x.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {x.shape}")


def observe_forward(p: dict, d: Dims, obs: np.ndarray, action: np.ndarray, is_first: np.ndarray,
                    uniform: np.ndarray, fitting: np.ndarray | None = None):
    """Posterior filtering over (B, T): returns hs (B,T,deter), zs (B,T,stoch), post/prior logits, cache.

    obs (B, T, obs) normalised; action (B, T, act) = a_{t-1}; is_first (B, T); uniform (B, T, G);
    fitting (B, 1) the fitting input c of each sequence (model/fitting.py), None without it.
    """
    B, T = obs.shape[:2]
    _check("obs", obs, (B, T, d.obs))
    _check("action", action, (B, T, d.act))
    _check("is_first", is_first, (B, T))
    _check("uniform", uniform, (B, T, d.groups))
    if (fitting is None) == d.fitting or (fitting is not None and fitting.shape != (B, 1)):
        raise ValueError(f"fitting: expected {(B, 1) if d.fitting else 'None'}, got "
                         f"{None if fitting is None else fitting.shape} (finetune.fitting_input)")
    fitting = None if fitting is None else np.asarray(fitting, obs.dtype)
    e_pre, c_enc = mlp_forward(p["enc"], obs)                           # (B, T, hidden)
    e, c_enc_elu = elu_forward(e_pre)
    h, z = initial_state(B, d, obs.dtype)
    hs = np.empty((B, T, d.deter), obs.dtype)
    zs = np.empty((B, T, d.stoch), obs.dtype)
    post_logits = np.empty((B, T, d.groups, d.classes), obs.dtype)
    steps = []
    resets = np.asarray(is_first).any(axis=0)                           # (T,): a step where some row starts over
    for t in range(T):
        point()                                                         # the learner steps aside here if the control thread acts
        keep = (1.0 - is_first[:, t].astype(obs.dtype))[:, None] if resets[t] else None   # (B, 1)
        if keep is None:
            h, c_tr = transition_forward(p, h, z, action[:, t], fitting, d.gated_action)
        else:
            h, c_tr = transition_forward(p, h * keep, z * keep, action[:, t] * keep, fitting, d.gated_action)
        logits, c_post = mlp_forward(p["post"], np.concatenate([h, e[:, t]], axis=-1))
        logits = logits.reshape(B, d.groups, d.classes)
        z3, _, c_st = D.onehot_sample_forward(logits, uniform[:, t])
        z = z3.reshape(B, d.stoch)
        hs[:, t], zs[:, t], post_logits[:, t] = h, z, logits
        steps.append((keep, c_tr, c_post, c_st))
    prior_logits, c_prior = mlp_forward(p["prior"], hs)                  # (B, T, stoch)
    prior_logits = prior_logits.reshape(B, T, d.groups, d.classes)
    cache = (c_enc, c_enc_elu, steps, c_prior)
    return hs, zs, post_logits, prior_logits, cache


def observe_backward(p: dict, d: Dims, cache, dhs: np.ndarray, dzs: np.ndarray,
                     dpost: np.ndarray, dprior: np.ndarray, grads: dict) -> None:
    """BPTT through `observe_forward`; accumulates parameter grads into `grads` (keyed like p)."""
    c_enc, c_enc_elu, steps, c_prior = cache
    B, T = dhs.shape[:2]
    dh_prior, g = mlp_backward(p["prior"], c_prior, dprior.reshape(B, T, d.stoch))
    tree_add_(grads["prior"], g)
    dhs = dhs + dh_prior                                                # (B, T, deter)
    de = np.empty((B, T, d.hidden), dhs.dtype)
    dh_next = np.zeros((B, d.deter), dhs.dtype)
    dz_next = np.zeros((B, d.stoch), dhs.dtype)
    sink = GradSink()                                                   # the per-step layers' grads, formed after the loop
    for t in range(T - 1, -1, -1):
        point()
        keep, c_tr, c_post, c_st = steps[t]
        dz = dzs[:, t] + dz_next
        dlogits = D.onehot_sample_backward(c_st, dz.reshape(B, d.groups, d.classes))
        dlogits += dpost[:, t]                                          # KL's gradient on the posterior
        dhe, _ = mlp_backward(p["post"], c_post, dlogits.reshape(B, d.stoch), sink=sink)
        de[:, t] = dhe[:, d.deter:]
        dh = dhs[:, t] + dhe[:, :d.deter]
        dh += dh_next
        dh_next, dz_next, _ = transition_backward(p, c_tr, dh, grads, d.stoch, d.act, sink)
        if keep is not None:                                            # a reset cuts the gradient
            dh_next, dz_next = dh_next * keep, dz_next * keep
    for name in ("post", "gru", "img_in"):
        tree_add_(grads[name], sink.grads(p[name]))
    de_pre = elu_backward(c_enc_elu, de)
    _, g = mlp_backward(p["enc"], c_enc, de_pre, need_dx=False)
    tree_add_(grads["enc"], g)


# ----------------------------------------------------------------------------- loss

def loss_forward(p: dict, d: Dims, cfg: Config, batch: dict, uniform: np.ndarray):
    """World-model loss on a preprocessed batch; returns (loss, metrics, cache).

    batch: obs (B,T,obs), action (B,T,act), is_first (B,T), reward (B,T), tau_prev (B,T,tau), all normalised;
    with the fitting input also fitting (B, 1).
    """
    m = cfg.model
    obs, tau_prev = batch["obs"], batch["tau_prev"]
    B, T = obs.shape[:2]
    _check("tau_prev", tau_prev, (B, T, d.tau))
    _check("reward", batch["reward"], (B, T))
    hs, zs, post, prior, c_obs = observe_forward(p, d, obs, batch["action"], batch["is_first"], uniform,
                                                 batch.get("fitting"))
    point()
    feat = np.concatenate([zs, hs], axis=-1)                            # (B, T, feat)
    dec, c_dec = mlp_forward(p["dec"], feat)
    dec_loss, c_dl = D.gauss_nll_forward(dec, obs)
    rew, c_rew = mlp_forward(p["rew"], np.concatenate([feat, tau_prev], axis=-1))
    rew_loss, c_rl = D.gauss_nll_forward(rew, batch["reward"][..., None])
    kl_loss, kl_value, c_kl = D.kl_balanced_forward(post, prior, m.kl_balance, m.free_nats)
    loss = m.kl_scale * kl_loss + m.decoder_loss_scale * dec_loss + m.reward_loss_scale * rew_loss
    metrics = {"wm/loss": float(loss), "wm/kl": float(kl_value), "wm/dec": float(dec_loss),
               "wm/rew": float(rew_loss)}
    cache = (c_obs, c_dec, c_dl, c_rew, c_rl, c_kl, hs, zs)
    return float(loss), metrics, cache


def loss_backward(p: dict, d: Dims, cfg: Config, cache) -> dict:
    """Gradient of the world-model loss with respect to every parameter (keyed like p)."""
    m = cfg.model
    c_obs, c_dec, c_dl, c_rew, c_rl, c_kl, hs, zs = cache
    grads = zeros_like(p)
    ddec = D.gauss_nll_backward(c_dl, m.decoder_loss_scale)
    dfeat, g = mlp_backward(p["dec"], c_dec, ddec)
    tree_add_(grads["dec"], g)
    point()
    drew = D.gauss_nll_backward(c_rl, m.reward_loss_scale)
    dfr, g = mlp_backward(p["rew"], c_rew, drew)
    tree_add_(grads["rew"], g)
    dfeat = dfeat + dfr[..., :d.feat]
    dpost, dprior = D.kl_balanced_backward(c_kl, m.kl_scale)
    observe_backward(p, d, c_obs, dfeat[..., d.stoch:], dfeat[..., :d.stoch], dpost, dprior, grads)
    return grads


def model_inputs(obs: np.ndarray, tau: np.ndarray, cfg: Config, n_joints: int = 1):
    """Raw (obs, tau_t) -> normalised (encoder input, tau input of the heads); one function for acting and training.

    Tracker: (obs, tau). The ablation (model.condition_on_tau False): ([obs; tau], empty).
    """
    o, t = preprocess_obs(obs, cfg, n_joints), preprocess_tau(tau, cfg, n_joints)
    if cfg.model.condition_on_tau:
        return o, t
    return np.concatenate([o, t], axis=-1), t[..., :0]


def prepare_batch(batch: dict, cfg: Config, n_joints: int = 1) -> dict:
    """Replay batch (raw units) -> model inputs (normalised float32); the fitting input is added by its caller
    (model/fitting.py: `fitting_input` of the batch's `this_fitting` rows)."""
    obs, tau = model_inputs(batch["obs"], batch["tau"], cfg, n_joints)
    tau_prev = preprocess_tau(batch["tau_prev"], cfg, n_joints)
    return {
        "obs": obs,
        "action": np.asarray(batch["action"], np.float32),
        "is_first": np.asarray(batch["is_first"], bool),
        "reward": np.asarray(batch["reward"], np.float32),
        "tau_prev": tau_prev if cfg.model.condition_on_tau else tau_prev[..., :0],
        "tau": tau,
    }


# ----------------------------------------------------------------------------- the task's reward of a decoded state

def decoded_reward_forward(p: dict, d: Dims, cfg: Config, feat: np.ndarray, tau: np.ndarray, effort: bool = True):
    """The paper's reward of the decoded observation of feat (..., feat) against tau's first target (..., tau).

    Both normalised as the model's inputs; the reward in its own units, as the replay holds it
    (and the reward head learns it). effort=False leaves out the pressure term (the residual controller
    charges its residual instead: actor_critic.py). Returns (reward (...), cache).
    """
    n = (d.obs - d.act) // 2                                             # obs = [angle (n), velocity (n), pressure (m)]
    t = cfg.task
    o, c_dec = mlp_forward(p["dec"], feat)                               # (..., obs) normalised
    r, d_angle, d_pressure = task_reward.reward_with_grads(
        o[..., :n] * t.angle_scale_deg, tau[..., :n] * t.angle_scale_deg,
        o[..., n:2 * n] * t.velocity_scale_dps, tau[..., n:2 * n] * t.velocity_scale_dps,
        o[..., 2 * n:] * (cfg.env.p_limit_kpa if effort else 0.0), t)
    do = np.zeros_like(o)                                                # dr / d(normalised decoded obs); velocity: 0
    do[..., :n] = d_angle * t.angle_scale_deg
    do[..., 2 * n:] = d_pressure * (cfg.env.p_limit_kpa if effort else 0.0)
    return r.astype(feat.dtype), (c_dec, do)


def decoded_reward_backward(p: dict, cache, dr: np.ndarray) -> np.ndarray:
    """Given dL/dr (...), return dL/dfeat (...,feat); the decoder's parameters get no gradient."""
    c_dec, do = cache
    dfeat, _ = mlp_backward(p["dec"], c_dec, dr[..., None] * do, need_grads=False)
    return dfeat


# ----------------------------------------------------------------------------- acting and open loop

def acting_fitting(d: Dims, batch: int) -> np.ndarray | None:
    """The fitting input when acting or rolling out: a policy acts in its own run's fitting (c = 1)."""
    return np.ones((batch, 1), np.float32) if d.fitting else None


def obs_step(p: dict, d: Dims, h: np.ndarray, z: np.ndarray, a_prev: np.ndarray, obs: np.ndarray,
             is_first: np.ndarray, uniform: np.ndarray | None):
    """One filtering step for the policy at run time: (h, z) after seeing normalised obs (B, obs).

    uniform=None takes the posterior's mode instead of a sample (deterministic evaluation). A policy
    acts in its own run's fitting: the fitting input, if any, is 1.
    """
    point()                                       # an evaluation on the learner thread steps aside too
    B = obs.shape[0]
    if np.any(is_first):
        keep = (1.0 - np.asarray(is_first, obs.dtype))[:, None]
        h, z, a_prev = h * keep, z * keep, a_prev * keep
    e, _ = elu_forward(mlp_forward(p["enc"], obs)[0])
    h, _ = transition_forward(p, h, z, a_prev, acting_fitting(d, B), d.gated_action)
    logits = mlp_forward(p["post"], np.concatenate([h, e], axis=-1))[0].reshape(B, d.groups, d.classes)
    if uniform is None:
        z = onehot_mode(logits).reshape(B, d.stoch)
    else:
        z = D.onehot_sample_forward(logits, uniform)[0].reshape(B, d.stoch)
    return h, z


def open_loop(p: dict, d: Dims, h: np.ndarray, z: np.ndarray, actions: np.ndarray,
              rng: np.random.Generator | None = None) -> np.ndarray:
    """Prior-only rollout under given actions (B, H, act); returns decoded obs (B, H, obs).

    actions[:, k] is the action applied after state k; output k is the prediction of o_{k+1}.
    rng=None uses the prior's mode at every step (the paper's world-model check). The fitting input,
    if any, is 1 (this run's fitting).
    """
    B, H = actions.shape[:2]
    out = np.empty((B, H, d.obs), np.float32)
    fitting = acting_fitting(d, B)
    for k in range(H):
        h, _ = transition_forward(p, h, z, actions[:, k], fitting, d.gated_action)
        logits = mlp_forward(p["prior"], h)[0].reshape(B, d.groups, d.classes)
        if rng is None:
            z = onehot_mode(logits).reshape(B, d.stoch)
        else:
            z = D.onehot_sample_forward(logits, rng.random((B, d.groups)).astype(np.float32))[0].reshape(B, d.stoch)
        out[:, k] = mlp_forward(p["dec"], np.concatenate([z, h], axis=-1))[0]
    return out
