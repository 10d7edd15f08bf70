"""The learner's maths again in PyTorch: a float64 agreement check and a NumPy/PyTorch timing, interleaved.

    pip install torch==2.13.0     # a test-only extra (.ci/run installs it): never a runtime dependency
    OPENBLAS_NUM_THREADS=1 python benchmarks/torch_anchor.py [--sizes default,large] [--rounds 5]
    OPENBLAS_NUM_THREADS=1 python benchmarks/torch_anchor.py --no-timing   # the agreement check only

The script follows the config: the check runs once per variant of the imagination (VARIANTS): the
imagined reward from the learnt head (ac.reward_source "head") or the paper's reward of the decoded
observation ("decoded"), and the residual controller (ac.controller "tracker+pid": the tuned PID runs
on the decoded observation, its state carried; the actor's mean is a residual effort on the PID's, its
reward charges the effort to the residual, and its gradient does not pass through the values).
It exits with status 1 when any agreement figure exceeds 1e-9 (TOLERANCE), naming it.

Check (float64): the project's agent is built, trained for a few updates (so no term sits at its
init point), and its weights are copied into PyTorch tensors. Both sides then run one world-model
loss and one actor-critic update on the same replay batch and the same noise (latent uniforms,
actor noise, tau windows), and the script prints the largest relative difference of each figure:
losses, every parameter gradient, the imagined returns, the mean action, and the parameters after
one Adam step with the global-norm clip binding. PyTorch's autograd stands in for the hand-written
backward passes, so agreement to round-off checks those.

What the PyTorch side writes out on its own: observation and tau normalisation; the encoder's
final ELU; the layer-normalised GRU with its -1 update bias; straight-through one-hot latents
(z = onehot + p - sg(p), drawn by inverse cdf); the prior over all states after the loop and
KL balancing with the project's free nats after averaging; the loss scales; the truncated
normal's reparameterised sample (implicit gradient at fixed noise, straight-through clip), its
analytic entropy and mean; tau windows drawn per imagined step; reward (the head, or the paper's
formula on the decoder's output) and slow-critic heads after the loop; the residual controller's PID (error on the first target, integral with clamping
anti-windup, low-passed derivative on the measured angle, the antagonistic split and both clamps)
with the residual effort added before the split; lambda-returns with gamma^k weights; the critic regressed to sg(R); the slow
critic starting as a copy of the critic; Adam with global-norm clipping over every part.

Timing (float32, one thread each): per part, a NumPy block then a PyTorch block, alternating for
--rounds rounds; the figure is the per-round ratio NumPy/PyTorch (below 1: NumPy is faster).
"""
from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")              # before numpy and torch are imported: one thread

import argparse  # noqa: E402
import math  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from speed import SIZES, synthetic_batch  # noqa: E402

try:
    import torch  # noqa: E402
    import torch.nn.functional as F  # noqa: E402
except ImportError:                               # pragma: no cover - the message is the point
    raise SystemExit("torch_anchor.py needs PyTorch: pip install torch==2.13.0 (a benchmark-only extra)")

from tracker_lite.config import make_config  # noqa: E402
from tracker_lite.control import build_pid  # noqa: E402
from tracker_lite.control.pid import PIDLaw  # noqa: E402
from tracker_lite.model import actor_critic as AC  # noqa: E402
from tracker_lite.model import world_model as WM  # noqa: E402
from tracker_lite.model.agent import Agent, pid_states_along, residual_starts  # noqa: E402
from tracker_lite.nn import distributions as D  # noqa: E402
from tracker_lite.nn.adam import adam_init, adam_update  # noqa: E402
from tracker_lite.nn.special import _COEF, _P_LOW  # noqa: E402
from tracker_lite.nn.tree import flatten, tree_astype, tree_map  # noqa: E402
from tracker_lite.run.driver import training_trajectories  # noqa: E402

SQRT2 = math.sqrt(2.0)
CLIP = 1.0 - 1e-6
TOLERANCE = 1e-9                                  # float64 agreement: round-off is ~1e-15, a wrong term ~1
VARIANTS = {                                      # what the imagination runs, as config overrides
    "head": {"ac.reward_source": "head"},
    "decoded": {"ac.reward_source": "decoded"},
    "tracker+pid": {"ac.reward_source": "decoded", "ac.controller": "tracker+pid"},
}
WIRE_PER_KPA = 10.0                               # the reward's pressure term is in the wire unit, 0.1 kPa


# ----------------------------------------------------------------------------- the maths, in PyTorch

def dense(p, x):
    return x @ p["w"] + p["b"]


def mlp(p, x):
    for i in range(len(p) - 1):
        x = F.elu(dense(p[f"l{i}"], x))
    return dense(p["out"], x)


def layernorm(p, x, eps=1e-3):
    m = x.mean(-1, keepdim=True)
    var = ((x - m) ** 2).mean(-1, keepdim=True)
    return p["g"] * (x - m) / torch.sqrt(var + eps) + p["b"]


def gru(p, x, h):
    S = h.shape[-1]
    pn = layernorm(p["ln"], dense(p["dense"], torch.cat([x, h], -1)))
    r = torch.sigmoid(pn[:, :S])
    c = torch.tanh(r * pn[:, S:2 * S])
    u = torch.sigmoid(pn[:, 2 * S:] - 1.0)
    return u * c + (1 - u) * h


def transition(wm, h, z, a):
    return gru(wm["gru"], F.elu(dense(wm["img_in"], torch.cat([z, a], -1))), h)


def onehot_st(logits, uniform, unimix=0.0):
    """Straight-through one-hot sample by inverse cdf: (..., G, K), uniform (..., G)."""
    K = logits.shape[-1]
    probs = torch.softmax(logits, -1)
    if unimix:
        probs = (1 - unimix) * probs + unimix / K
    k = (torch.cumsum(probs, -1) <= uniform[..., None]).sum(-1).clamp(max=K - 1)
    onehot = F.one_hot(k, K).to(logits.dtype)
    return onehot + probs - probs.detach()


def kl(post, prior):
    """KL(post || prior) summed over groups: (..., G, K) -> (...,)."""
    lq, lp = torch.log_softmax(post, -1), torch.log_softmax(prior, -1)
    return (lq.exp() * (lq - lp)).sum((-1, -2))


def gauss(pred, target):
    return 0.5 * ((pred - target) ** 2).sum(-1).mean()


def Phi(x):
    return 0.5 * torch.special.erfc(-x / SQRT2)


def phi(x):
    return torch.exp(-0.5 * x * x) / math.sqrt(2 * math.pi)


def _poly(x, coefs):
    out = torch.full_like(x, coefs[-1])
    for c in coefs[-2::-1]:
        out = out * x + c
    return out


def lower_ppf(p, steps):
    """Acklam's approximation of Phi^-1 on (0, 1/2] (the project's special._lower_ppf), then Halley steps."""
    C = torch.tensor(_COEF.T)                                    # (4, 12): central num, den, tail num, den
    q = torch.clamp(p, min=_P_LOW) - 0.5
    r = q * q
    t = torch.sqrt(-2.0 * torch.log(p))
    central = q * _poly(r, C[0, :6].tolist()) / _poly(r, C[1, :6].tolist())
    tail = _poly(t, C[2, 6:].tolist()) / _poly(t, C[3, 6:].tolist())
    x = torch.where(p >= _P_LOW, central, tail)
    for _ in range(steps):
        w = (Phi(x) - p) / phi(x)
        x = x - w / (1.0 + 0.5 * x * w)
    return x


def trunc_stats(raw):
    m = raw.shape[-1] // 2
    mu = torch.tanh(raw[..., :m])
    sigma = 2 * torch.sigmoid(raw[..., m:] / 2) + 0.1
    alpha, beta = (-1 - mu) / sigma, (1 - mu) / sigma
    cdf_a, sf_b = Phi(alpha), Phi(-beta)
    return mu, sigma, alpha, beta, cdf_a, sf_b, 1 - cdf_a - sf_b


def trunc_sample(raw, u):
    """a = mu + sigma Phi^-1(Phi(alpha) + u Z), differentiated implicitly at fixed u; clip straight-through."""
    mu, sigma, alpha, beta, cdf_a, sf_b, Z = trunc_stats(raw)
    with torch.no_grad():
        lo, hi = cdf_a + u * Z, sf_b + (1 - u) * Z
        lower = lo <= 0.5
        xi0 = lower_ppf(torch.where(lower, lo, hi).clamp(min=1e-300), 0 if raw.dtype == torch.float32 else 1)
        xi0 = torch.maximum(torch.minimum(torch.where(lower, xi0, -xi0), beta), alpha)
    target = (1 - u) * Phi(alpha) + u * Phi(beta)          # = Phi(xi) at the sample
    xi = xi0 + (target - target.detach()) / phi(xi0)       # value xi0, gradient d target / phi(xi)
    a = mu + sigma * xi
    return a + (a.clamp(-CLIP, CLIP) - a).detach()


def trunc_entropy(raw):
    mu, sigma, alpha, beta, cdf_a, sf_b, Z = trunc_stats(raw)
    N = alpha * phi(alpha) - beta * phi(beta)
    return (0.5 * math.log(2 * math.pi * math.e) + torch.log(sigma * Z) + N / (2 * Z)).sum(-1)


def trunc_mean(raw):
    mu, sigma, alpha, beta, cdf_a, sf_b, Z = trunc_stats(raw)
    return (mu + sigma * (phi(alpha) - phi(beta)) / Z).clamp(-CLIP, CLIP)


def normalise(batch, cfg, dtype):
    """Raw replay batch -> (obs, action, keep, reward, tau, tau_prev) tensors, the project's scales.

    A batch that is already normalised (keys "normalised": True, as `check` makes it) passes through.
    """
    if batch.get("normalised"):
        T = lambda k: torch.as_tensor(np.asarray(batch[k]), dtype=dtype)
        return T("obs"), T("action"), 1.0 - T("is_first"), T("reward"), T("tau"), T("tau_prev")
    t = cfg.task
    obs_scale = torch.tensor([t.angle_scale_deg, t.velocity_scale_dps, cfg.env.p_limit_kpa, cfg.env.p_limit_kpa], dtype=dtype)
    tau_scale = torch.tensor([t.angle_scale_deg, t.velocity_scale_dps] * t.lookahead, dtype=dtype)
    T = lambda k: torch.as_tensor(np.asarray(batch[k]), dtype=dtype)
    keep = 1.0 - torch.as_tensor(np.asarray(batch["is_first"]), dtype=dtype)
    return T("obs") / obs_scale, T("action"), keep, T("reward"), T("tau") / tau_scale, T("tau_prev") / tau_scale


def wm_loss(wm, cfg, d, batch, uniform, dtype):
    """World-model loss; returns (loss, hs (B,T,deter), zs (B,T,stoch), tau (B,T,tau), parts)."""
    m = cfg.model
    obs, action, keep, reward, tau, tau_prev = normalise(batch, cfg, dtype)
    B, T = obs.shape[:2]
    e = F.elu(mlp(wm["enc"], obs))                                          # the encoder's final ELU
    h = torch.zeros(B, d.deter, dtype=dtype)
    z = torch.zeros(B, d.stoch, dtype=dtype)
    hs, zs, posts = [], [], []
    for t in range(T):
        k = keep[:, t, None]
        h = transition(wm, h * k, z * k, action[:, t] * k)
        logits = mlp(wm["post"], torch.cat([h, e[:, t]], -1)).reshape(B, d.groups, d.classes)
        z = onehot_st(logits, uniform[:, t]).reshape(B, d.stoch)
        hs.append(h), zs.append(z), posts.append(logits)
    hs, zs, post = torch.stack(hs, 1), torch.stack(zs, 1), torch.stack(posts, 1)
    prior = mlp(wm["prior"], hs).reshape(B, T, d.groups, d.classes)         # once over all states
    feat = torch.cat([zs, hs], -1)
    dec_loss = gauss(mlp(wm["dec"], feat), obs)
    rew_loss = gauss(mlp(wm["rew"], torch.cat([feat, tau_prev], -1)), reward[..., None])
    value = kl(post, prior).mean()
    kl_prior = torch.clamp(kl(post.detach(), prior).mean(), min=m.free_nats)   # free nats after averaging
    kl_post = torch.clamp(kl(post, prior.detach()).mean(), min=m.free_nats)
    kl_loss = m.kl_balance * kl_prior + (1 - m.kl_balance) * kl_post
    loss = m.kl_scale * kl_loss + m.decoder_loss_scale * dec_loss + m.reward_loss_scale * rew_loss
    return loss, hs, zs, tau, {"kl": value, "dec": dec_loss, "rew": rew_loss}


def decoded_reward(wm, cfg, d, feat, tau, effort=True):
    """The paper's reward (section III-D) of the decoded observation dec(feat) against tau's first target.

    r = -sum_i [((theta_i - theta_hat_i) / alpha)^2 + I_i / beta] - sum_j (p_j / gamma)^2, theta in
    degrees, I_i = 1 where decoded and target velocity have opposite signs (no gradient), p in 0.1 kPa.
    """
    t, n = cfg.task, (d.obs - d.act) // 2                                    # obs = [angle (n), velocity (n), pressure (m)]
    o = mlp(wm["dec"], feat)
    angle, target = o[..., :n] * t.angle_scale_deg, tau[..., :n] * t.angle_scale_deg
    wrong_way = (o[..., n:2 * n] * tau[..., n:2 * n] < 0).to(o.dtype)        # the scales are positive
    pressure = o[..., 2 * n:] * (cfg.env.p_limit_kpa * WIRE_PER_KPA) * (1.0 if effort else 0.0)
    return (-(((angle - target) / t.alpha) ** 2 + wrong_way / t.beta).sum(-1)
            - ((pressure / t.gamma) ** 2).sum(-1))


def clip_st(x, lo, hi, closed=False):
    """clip(x, lo, hi) whose gradient passes strictly inside (lo, hi), as the project's clamps do (closed:
    on [lo, hi], as the PID's integral clamp does)."""
    inside = ((x >= lo) & (x <= hi)) if closed else ((x > lo) & (x < hi))
    return torch.where(inside, x, torch.minimum(torch.maximum(x, lo), hi).detach())


def pid_step(law, state, angle, target, target_vel):
    """One PID step for a batch (control/pid.py's law, written out): angle, target (N, n) deg -> (effort u (N, n), state).

    e = target - angle; D = a D + (1 - a) (-(angle - prev) / dt) once there is a previous angle;
    I = I + e dt, held by clamping anti-windup where e drives the output past a limit (set to the value
    that reaches the limit when that is beyond I), then kept within the effort range over ki;
    u = kff (target - centre) + kv target_vel + kp e + ki I + kd D clipped to the effort range (`pid_split`
    makes the pressures).
    """
    g, dt, f64 = law.gains, law.dt, angle.dtype
    lo_np, hi_np = law.effort_limits()
    lo, hi = torch.tensor(lo_np, dtype=f64), torch.tensor(hi_np, dtype=f64)
    e = target - angle
    has_prev = state["has_prev"]
    d_raw = torch.where(has_prev, -(angle - state["prev_angle"]) / dt, torch.zeros_like(angle))
    d_state = g.d_filter * state["d_state"] + (1.0 - g.d_filter) * d_raw
    base = g.kff * (target - g.ff_center_deg) + g.kv * target_vel + g.kp * e + g.kd * d_state
    i_prev = state["integral"]
    integral = i_prev + e * dt
    if g.ki > 0:
        u_try = base + g.ki * integral
        at_hi, at_lo = (u_try > hi) & (e > 0), (u_try < lo) & (e < 0)
        to_hi, to_lo = (hi - base) / g.ki, (lo - base) / g.ki
        integral = torch.where(at_hi, torch.where(to_hi > i_prev, to_hi, i_prev), integral)
        integral = torch.where(at_lo, torch.where(to_lo < i_prev, to_lo, i_prev), integral)
        integral = clip_st(integral, lo / g.ki, hi / g.ki, closed=True)
    u = clip_st(base + g.ki * integral, lo, hi)
    return u, {"integral": integral, "d_state": d_state, "prev_angle": angle, "has_prev": torch.ones_like(has_prev)}


def pid_split(law, u):
    """Effort u (N, n) -> pressures (N, m): p_flexor = floor + max(u, 0), p_extensor = floor + max(-u, 0), in [0, p_limit]."""
    g, f64 = law.gains, u.dtype
    p = torch.stack([g.floor_kpa + F.relu(u), g.floor_kpa + F.relu(-u)], -1).reshape(u.shape[0], -1)  # f0 e0 f1 e1
    return clip_st(p, torch.zeros((), dtype=f64), torch.tensor(law.p_limit, dtype=f64))


def actor_raw(actor, feedforward, n, feat, tau, envelope=None):
    """The actor's raw output: on [sg(s); tau], or for the residual (feedforward, with its envelope) one on the
    target's motion: the MLP of tau with each angle taken from the window's first, minus its output at a still
    target, times a gate that is 1 inside the envelope and falls linearly to 0 at 1.5 times it (the mean part)."""
    if not feedforward:
        return mlp(actor, torch.cat([feat.detach(), tau], -1))
    N, D = tau.shape
    w = tau.reshape(N, D // (2 * n), 2, n)                                      # (N, l, [angle|vel], n)
    phi = torch.stack([w[:, :, 0] - w[:, :1, 0], w[:, :, 1]], 2).reshape(N, D)
    raw = mlp(actor, torch.cat([phi, torch.zeros(1, D, dtype=tau.dtype)], 0))
    m = raw.shape[-1] // 2
    gate = ((1.5 - (phi.abs() / torch.as_tensor(envelope, dtype=tau.dtype)).amax(-1)) / 0.5).clamp(0.0, 1.0)
    return torch.cat([(raw[:N, :m] - raw[N:, :m]) * gate[:, None], raw[:N, m:]], -1)


def imagine(wm, actor, slow, cfg, d, h, z, taus, noise, uniform, pid=None, feedforward=None, envelope=None):
    """Imagined rollout and both losses: returns (actor loss, critic inputs, returns, weights, raws).

    pid (the residual controller): {"law", "state" (start states' PID state as tensors)}; the PID acts on
    the decoded observation of s_k and tau_k's first target; the actor's mean x_k (not a sample) gives the
    residual effort r_k = residual_kpa (x_flexor - x_extensor) / 2, added to the PID's effort before its split;
    r_{k+1} charges the effort to r_k, not to the decoded pressure; the values enter R as constants.
    feedforward: the actor's form (actor_raw), by default the residual controller's when cfg has it.
    """
    if feedforward is None:
        feedforward = cfg.ac.controller == "tracker+pid"
    ac = cfg.ac
    H = noise.shape[1]
    feats, raws = [torch.cat([z, h], -1)], []
    n = (d.obs - d.act) // 2
    if pid is not None:
        t = cfg.task
        state = pid["state"]
        lo, hi = (torch.tensor(v, dtype=h.dtype) for v in pid["law"].effort_limits())
        residuals = []
    for k in range(H):
        raw = actor_raw(actor, feedforward, n, feats[k], taus[:, k], envelope)                 # sg(s_k), tau drawn for step k
        if pid is None:
            a = trunc_sample(raw, noise[:, k])
        else:                                                                   # the command sent, as an action
            x = trunc_mean(raw)
            angle = mlp(wm["dec"], feats[k])[:, :n] * t.angle_scale_deg         # decoded, gradient into s_k
            u, state = pid_step(pid["law"], state, angle, taus[:, k, :n] * t.angle_scale_deg,
                                taus[:, k, n:2 * n] * t.velocity_scale_dps)
            residuals.append(ac.residual_kpa * 0.5 * (x[:, 0::2] - x[:, 1::2]))
            a = pid_split(pid["law"], clip_st(u + residuals[-1], lo, hi)) * (2.0 / cfg.env.p_limit_kpa) - 1.0
        h = transition(wm, h, z, a)
        z = onehot_st(mlp(wm["prior"], h).reshape(-1, d.groups, d.classes), uniform[:, k]).reshape(-1, d.stoch)
        feats.append(torch.cat([z, h], -1))
        raws.append(raw)
    feats, raws = torch.stack(feats, 1), torch.stack(raws, 1)
    if ac.reward_source == "decoded":                                           # heads after the loop: r_{k+1}
        r = decoded_reward(wm, cfg, d, feats[:, 1:], taus[:, :H], effort=pid is None)
        if pid is not None:
            r = r - (((torch.stack(residuals, 1) * WIRE_PER_KPA) / cfg.task.gamma) ** 2).sum(-1)
    else:
        r = mlp(wm["rew"], torch.cat([feats[:, 1:], taus[:, :H]], -1))[..., 0]
    v = mlp(slow, torch.cat([feats, taus], -1))[..., 0]                        # v_k, k = 0..H
    if pid is not None:                                                         # the residual: no gradient through v
        v = v.detach()
    R, nxt = [None] * H, v[:, H]
    for k in range(H - 1, -1, -1):
        nxt = r[:, k] + ac.discount * ((1 - ac.lam) * v[:, k + 1] + ac.lam * nxt)
        R[k] = nxt
    R = torch.stack(R, 1)
    w = ac.discount ** torch.arange(H, dtype=R.dtype)                          # gamma^k on step k
    actor_loss = -(w * (R + ac.entropy * trunc_entropy(raws))).mean()
    return actor_loss, torch.cat([feats[:, :H], taus[:, :H]], -1).detach(), R, w, raws


def critic_loss(critic, x, R, w):
    return (w * 0.5 * (mlp(critic, x)[..., 0] - R.detach()) ** 2).mean()


def adam_step(params, grads, state, lr, eps, clip, wd=0.0, b1=0.9, b2=0.999):
    """The project's Adam (nn/adam.py) with global-norm clipping over every leaf of the tree."""
    with torch.no_grad():
        norm = torch.sqrt(sum((g.double() ** 2).sum() for g in grads)).item()
        scale = 1.0 if (clip is None or clip <= 0 or norm <= clip) else clip / norm
        if scale != 1.0:
            grads = torch._foreach_mul(grads, scale)
        state["t"] += 1
        t = state["t"]
        step = lr * math.sqrt(1 - b2 ** t) / (1 - b1 ** t)
        if wd:
            torch._foreach_mul_(params, 1 - wd)
        torch._foreach_mul_(state["m"], b1)
        torch._foreach_add_(state["m"], grads, alpha=1 - b1)
        torch._foreach_mul_(state["v"], b2)
        torch._foreach_addcmul_(state["v"], grads, grads, value=1 - b2)
        denom = torch._foreach_sqrt(state["v"])
        torch._foreach_add_(denom, eps * math.sqrt(1 - b2 ** t))
        torch._foreach_addcdiv_(params, state["m"], denom, value=-step)
    return norm


def to_torch(tree, dtype, grad=False):
    return tree_map(lambda a: torch.tensor(np.asarray(a), dtype=dtype, requires_grad=grad), tree)


def leaves(tree):
    return list(flatten(tree).values())


def rel(a, b) -> float:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.linalg.norm(a - b) / max(np.linalg.norm(a), np.linalg.norm(b), 1e-300))


# ----------------------------------------------------------------------------- agreement check (float64)

def variant_config(size: str, variant: str):
    return make_config("default", {**SIZES[size], **VARIANTS[variant]})


def residual_pid(cfg) -> PIDLaw:
    """The PID a tracker+pid agent learns its residual on: the preset's gains, one joint, two muscles."""
    return PIDLaw.make(build_pid(cfg).gains, 1, 2, cfg.env.p_limit_kpa, cfg.env.control_period_s)


def trained_agent(size: str, updates: int, variant: str = "decoded"):
    cfg = variant_config(size, variant)
    if cfg.finetune.fitting_input:
        raise SystemExit("torch_anchor.py covers the preset without finetune.fitting_input")
    pid = residual_pid(cfg) if cfg.ac.controller == "tracker+pid" else None
    agent = Agent(cfg, training_trajectories(cfg, 0), seed=0, pid=pid)
    slow_init = rel(np.concatenate([v.ravel() for v in leaves(agent.slow_critic)]),
                    np.concatenate([v.ravel() for v in leaves(agent.critic)]))
    batch = synthetic_batch(cfg, agent.d)
    for _ in range(updates):
        agent.train(batch)
    return cfg, agent, batch, slow_init


def pid_start(law: PIDLaw, batch: dict, idx: np.ndarray, as_tensor: bool):
    """The PID's state before each chosen start state (the collector's PID run along the replay window)."""
    state = {k: v[idx] for k, v in pid_states_along(law, batch)[0].items()}
    if not as_tensor:
        return state
    return {k: torch.as_tensor(v) if v.dtype == bool else torch.tensor(v, dtype=torch.float64) for k, v in state.items()}


def check(size: str, variant: str = "decoded", warm: int = 3, torch_variant: str | None = None):
    """The agreement check at one size and variant (VARIANTS); returns (lines, {figure: relative difference}).

    torch_variant gives the PyTorch side another variant than the NumPy side (a check that must fail).
    """
    f64 = torch.float64
    cfg, agent, batch, slow_init = trained_agent(size, warm, variant)
    cfg_t = variant_config(size, torch_variant or variant)
    d, rng = agent.d, np.random.default_rng(5)
    B, T = batch["obs"].shape[:2]
    fig = {"slow critic copy": slow_init}
    out = [f"size {size}, {variant} ({', '.join(f'{k} {v}' for k, v in VARIANTS[variant].items())}), float64, after "
           f"{warm} updates; relative difference NumPy vs PyTorch (norm-wise):",
           f"  slow critic starts as a copy of the critic: {slow_init:.1e}"]

    # world model: loss and every gradient
    wm64 = tree_astype(agent.wm, np.float64)
    data32 = WM.prepare_batch(batch, cfg)
    data = {k: (None if v is None else v.astype(np.float64) if v.dtype == np.float32 else v)
            for k, v in data32.items()}
    norm_t = normalise(batch, cfg, torch.float32)           # the project normalises in float32: compare at that
    norm_np = [data32["obs"], data32["action"], 1.0 - data32["is_first"], data32["reward"], data32["tau"],
               data32["tau_prev"]]
    fig["normalisation"] = max(rel(a, b.numpy()) for a, b in zip(norm_np, norm_t))
    out.append(f"  observation and tau normalisation (float32, as the project's): {fig['normalisation']:.1e}")
    uniform = rng.random((B, T, d.groups))
    loss_np, metrics, cache = WM.loss_forward(wm64, d, cfg, data, uniform)
    grads_np = WM.loss_backward(wm64, d, cfg, cache)
    wm_t = to_torch(wm64, f64, grad=True)
    same = {"normalised": True, **{k: v for k, v in data.items() if v is not None}}   # then the same inputs
    loss_t, hs_t, zs_t, tau_t, parts = wm_loss(wm_t, cfg, d, same, torch.tensor(uniform), f64)
    g_t = torch.autograd.grad(loss_t, leaves(wm_t))
    worst = max((rel(g, gt.numpy()), k) for (k, g), gt in zip(flatten(grads_np).items(), g_t))
    fig.update({"WM loss": rel(loss_np, loss_t.item()), "WM KL": rel(metrics["wm/kl"], parts["kl"].item()),
                "WM decoder loss": rel(metrics["wm/dec"], parts["dec"].item()),
                "WM reward loss": rel(metrics["wm/rew"], parts["rew"].item()), f"WM gradient {worst[1]}": worst[0]})
    out.append(f"  WM loss {loss_np:.6g}: {fig['WM loss']:.1e}  (KL {metrics['wm/kl']:.3g} vs free nats "
               f"{cfg.model.free_nats}: {fig['WM KL']:.1e}; decoder {fig['WM decoder loss']:.1e}; "
               f"reward {fig['WM reward loss']:.1e})")
    out.append(f"  WM gradients, worst of {len(g_t)} leaves: {worst[0]:.1e} ({worst[1]})")

    # Adam with the global-norm clip binding (half the gradient norm), over every part of the tree
    norm = math.sqrt(sum(float(np.sum(g ** 2)) for g in leaves(grads_np)))
    p_np, st_np = tree_astype(wm64, np.float64), adam_init(wm64)
    adam_update(p_np, grads_np, st_np, cfg.model.lr, cfg.model.eps, 0.5 * norm, 1e-3)
    p_t = [v.detach().clone() for v in leaves(wm_t)]
    st_t = {"m": [torch.zeros_like(v) for v in p_t], "v": [torch.zeros_like(v) for v in p_t], "t": 0}
    adam_step(p_t, list(g_t), st_t, cfg.model.lr, cfg.model.eps, 0.5 * norm, 1e-3)
    fig["WM Adam step"] = max(rel(a - b, pt.numpy() - b) for a, b, pt in zip(leaves(p_np), leaves(wm64), p_t))
    out.append(f"  WM Adam step with the clip binding (clip = norm / 2) and weight decay, worst leaf's step: "
               f"{fig['WM Adam step']:.1e}")

    # actor-critic: imagined returns, both losses, every gradient, the mean action
    H, n = cfg.ac.imagined_steps, min(cfg.ac.start_states or B * T, B * T)
    idx = rng.choice(B * T, size=n, replace=False)
    h0, z0 = cache[-2].reshape(B * T, -1)[idx], cache[-1].reshape(B * T, -1)[idx]
    taus = agent.tau_bank.sample(rng, n, H + 1).astype(np.float64)               # a window per start, per step
    noise, uni = rng.random((n, H, d.act)), rng.random((n, H, d.groups))
    actor64, critic64, slow64 = (tree_astype(t, np.float64) for t in (agent.actor, agent.critic, agent.slow_critic))
    base = None if agent.pid is None else AC.PIDBase(agent.pid, pid_start(agent.pid, batch, idx, False),
                                                     cfg.ac.residual_kpa, cfg.env.p_limit_kpa, agent.ff_envelope)
    img, c_img = AC.imagine_forward(wm64, d, actor64, slow64, cfg, h0, z0, taus, noise, uni, base=base)
    a_loss = AC.actor_loss(img, cfg)
    a_grads = AC.actor_backward(wm64, d, actor64, slow64, cfg, img, c_img)
    c_loss, c_grads = AC.critic_loss_and_grads(critic64, img)
    actor_t, critic_t = to_torch(actor64, f64, True), to_torch(critic64, f64, True)
    wm_c, slow_c = to_torch(wm64, f64), to_torch(slow64, f64)
    T_ = lambda a: torch.tensor(a, dtype=f64)
    pid_t = None
    if cfg_t.ac.controller == "tracker+pid":
        law = agent.pid or residual_pid(cfg_t)
        pid_t = {"law": law, "state": pid_start(law, batch, idx, True)}
    aloss_t, x_t, R_t, w_t, raws_t = imagine(wm_c, actor_t, slow_c, cfg_t, d, T_(h0), T_(z0), T_(taus), T_(noise), T_(uni),
                                             pid_t, cfg.ac.controller == "tracker+pid", agent.ff_envelope)   # the actor's own form
    ga_t = torch.autograd.grad(aloss_t, leaves(actor_t))
    closs_t = critic_loss(critic_t, x_t, R_t, w_t)
    gc_t = torch.autograd.grad(closs_t, leaves(critic_t))
    wa = max((rel(g, gt.numpy()), k) for (k, g), gt in zip(flatten(a_grads).items(), ga_t))
    wc = max((rel(g, gt.numpy()), k) for (k, g), gt in zip(flatten(c_grads).items(), gc_t))
    raws = raws_t.detach()
    fig.update({"imagined returns": rel(img.returns, R_t.detach().numpy()), "gamma^k weights": rel(img.weights, w_t.numpy()),
                "actor loss": rel(a_loss, aloss_t.item()), "critic loss": rel(c_loss, closs_t.item()),
                f"actor gradient {wa[1]}": wa[0], f"critic gradient {wc[1]}": wc[0],
                "mean action": rel(D.actor_mean(raws.numpy()), trunc_mean(raws).numpy()),
                "entropy": rel(D.actor_entropy_forward(raws.numpy())[0], trunc_entropy(raws).numpy())})
    out.append(f"  imagined returns (N {n}, H {H}): {fig['imagined returns']:.1e}; gamma^k weights "
               f"{fig['gamma^k weights']:.1e}")
    out.append(f"  actor loss {a_loss:.6g}: {fig['actor loss']:.1e}; critic loss {c_loss:.6g}: {fig['critic loss']:.1e}")
    out.append(f"  actor gradients (dynamics gradient through the frozen world model), worst leaf: {wa[0]:.1e} ({wa[1]})")
    out.append(f"  critic gradients, worst leaf: {wc[0]:.1e} ({wc[1]})")
    out.append(f"  mean action of the truncated normal over the imagined raws: {fig['mean action']:.1e}; "
               f"entropy {fig['entropy']:.1e}")
    if base is not None:
        out.append("  " + pid_branches(c_img[0]))
    return out, fig


def pid_branches(steps) -> str:
    """How often the rollout's PID steps took each branch, so the agreement is seen to cover them."""
    src = np.stack([s[1][2][1] for s in steps])                        # (H, N, n): 0 plain, 1 held, 2 set, 3 clipped
    u_free = np.stack([s[1][2][2] for s in steps])                     # the PID's effort inside its range
    free = np.stack([s[1][3] for s in steps])                          # effort + residual inside the range
    p_free = np.stack([s[1][4][1] for s in steps])                     # each pressure inside (0, p_limit)
    share = lambda x: f"{100 * float(np.mean(x)):.0f} %"               # noqa: E731
    return (f"PID in imagination, share of steps: integral held {share(src == 1)}, set to the limit {share(src == 2)}, "
            f"clipped {share(src == 3)}; PID effort clipped {share(~u_free)}; with the residual clipped "
            f"{share(~free)}; a pressure clamped {share(~p_free)}")


def failures(fig: dict) -> list[str]:
    """The figures above TOLERANCE (a NaN fails too), as 'name: value'."""
    return [f"{k}: {v:.1e}" for k, v in fig.items() if not v <= TOLERANCE]


# ----------------------------------------------------------------------------- timing (float32), interleaved

class TorchLearner:
    """The same update in PyTorch, float32, fed the NumPy agent's starting weights and batch."""

    def __init__(self, agent, cfg, batch):
        f32 = torch.float32
        self.cfg, self.d, self.batch, self.agent = cfg, agent.d, batch, agent
        self.wm, self.actor, self.critic = (to_torch(t, f32, True) for t in (agent.wm, agent.actor, agent.critic))
        self.slow = to_torch(agent.slow_critic, f32)
        self.opt = {k: {"m": [torch.zeros_like(v) for v in leaves(t)], "v": [torch.zeros_like(v) for v in leaves(t)], "t": 0}
                    for k, t in (("wm", self.wm), ("actor", self.actor), ("critic", self.critic))}
        self.rng = np.random.default_rng(1)
        self.post = None
        self.pid_state = None                    # tracker+pid: the PID's state before each replay step (B*T, ...)
        if agent.pid is not None:
            self.pid_state = {k: torch.as_tensor(v) if v.dtype == bool else torch.tensor(v, dtype=f32)
                              for k, v in pid_states_along(agent.pid, batch)[0].items()}

    def wm_update(self):
        cfg, d = self.cfg, self.d
        B, T = self.batch["obs"].shape[:2]
        loss, hs, zs, tau, _ = wm_loss(self.wm, cfg, d, self.batch, torch.rand(B, T, d.groups), torch.float32)
        params = leaves(self.wm)
        grads = torch.autograd.grad(loss, params)
        adam_step(params, list(grads), self.opt["wm"], cfg.model.lr, cfg.model.eps, cfg.model.clip, cfg.model.weight_decay)
        self.post = (hs.detach().reshape(B * T, -1), zs.detach().reshape(B * T, -1))

    def ac_update(self):
        cfg, d = self.cfg, self.d
        h, z = self.post
        N = h.shape[0]
        n, H = min(cfg.ac.start_states or N, N), cfg.ac.imagined_steps
        idx = torch.as_tensor(self.rng.choice(N, size=n, replace=False))
        taus = torch.from_numpy(self.agent.tau_bank.sample(self.rng, n, H + 1))
        wm = tree_map(lambda v: v.detach(), self.wm)
        pid = None if self.pid_state is None else {
            "law": self.agent.pid, "state": {k: v[idx] for k, v in self.pid_state.items()}}
        aloss, x, R, w, _ = imagine(wm, self.actor, self.slow, cfg, d, h[idx], z[idx], taus,
                                    torch.rand(n, H, d.act), torch.rand(n, H, d.groups), pid,
                                    envelope=self.agent.ff_envelope)
        ap = leaves(self.actor)
        adam_step(ap, list(torch.autograd.grad(aloss, ap)), self.opt["actor"], cfg.ac.actor_lr, cfg.ac.eps, cfg.ac.clip)
        cp = leaves(self.critic)
        closs = critic_loss(self.critic, x, R, w)
        adam_step(cp, list(torch.autograd.grad(closs, cp)), self.opt["critic"], cfg.ac.critic_lr, cfg.ac.eps, cfg.ac.clip)

    def policy_setup(self):
        d = self.d
        self.carry = (torch.zeros(1, d.deter), torch.zeros(1, d.stoch), torch.zeros(1, d.act), torch.ones(1))
        obs, _, _, _, tau, _ = normalise({k: v[:1, :1] for k, v in self.batch.items()}, self.cfg, torch.float32)
        self.obs1, self.tau1 = obs[:, 0], tau[:, 0]

    @torch.no_grad()
    def policy_step(self):
        """The policy step as Agent.act does it: filter one observation, then the actor's mean action."""
        d, wm = self.d, self.wm
        h, z, a, first = self.carry
        keep = (1.0 - first)[:, None]
        e = F.elu(mlp(wm["enc"], self.obs1))
        h = transition(wm, h * keep, z * keep, a * keep)
        logits = mlp(wm["post"], torch.cat([h, e], -1)).reshape(1, d.groups, d.classes)
        z = onehot_st(logits, torch.rand(1, d.groups)).reshape(1, d.stoch)
        a = trunc_mean(actor_raw(self.actor, self.cfg.ac.controller == "tracker+pid", (d.obs - d.act) // 2,
                                 torch.cat([z, h], -1), self.tau1, self.agent.ff_envelope))
        self.carry = (h, z, a, torch.zeros(1))


def timing(size: str, rounds: int, updates: int, steps: int, variant: str) -> list[str]:
    """Interleaved NumPy / PyTorch timing of one variant. With the residual controller both sides get the PID's
    states along the batch ready (Agent.train computes them per update); the policy step times the networks only."""
    torch.set_num_threads(1)
    cfg, agent, batch, _ = trained_agent(size, 1, variant)
    pid_state, starts = (None, None) if agent.pid is None else residual_starts(agent.pid, batch, cfg.ac.imagined_steps)
    tl = TorchLearner(agent, cfg, batch)
    post = [agent.train_world_model(batch)[1]]
    carry = [agent.init_state(1)]
    obs, tau1 = batch["obs"][:1, 0], batch["tau"][:1, 0]

    def np_wm():
        post[0] = agent.train_world_model(batch)[1]

    def np_ac():
        h, z, tau, ctx = post[0]
        agent._train_actor_critic(h, z, tau, starts, ctx, pid_state)

    def np_pol():
        carry[0], _ = agent.act(carry[0], obs, tau1, explore=False)
    tl.policy_setup()
    tl.wm_update(), tl.ac_update(), tl.policy_step()          # warm-up both sides
    np_wm(), np_ac(), np_pol()
    parts = (("WM update", np_wm, tl.wm_update, updates), ("AC update", np_ac, tl.ac_update, updates),
             ("policy step", np_pol, tl.policy_step, steps))
    res = {name: ([], []) for name, *_ in parts}
    for _ in range(rounds):
        for name, f_np, f_t, n in parts:
            for side, fn in ((0, f_np), (1, f_t)):
                ts = []
                for _ in range(n):
                    t0 = time.perf_counter()
                    fn()
                    ts.append(time.perf_counter() - t0)
                res[name][side].append(1e3 * statistics.median(ts))
    out = [f"size {size}, {variant}, float32, one thread; {rounds} rounds, NumPy then PyTorch per part; ms per call, median [min - max]",
           f"  {'part':<12}{'NumPy':>26}{'PyTorch':>26}   NumPy/PyTorch per round: median [min - max]"]
    for name, (a, b) in res.items():
        r = [x / y for x, y in zip(a, b)]
        cell = lambda xs: f"{statistics.median(xs):.3g} [{min(xs):.3g} - {max(xs):.3g}]"
        out.append(f"  {name:<12}{cell(a):>26}{cell(b):>26}   {statistics.median(r):.2f} [{min(r):.2f} - {max(r):.2f}]")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="default,large", help="comma list of: " + ", ".join(SIZES))
    ap.add_argument("--variants", default=",".join(VARIANTS), help="what the check covers: " + ", ".join(VARIANTS))
    ap.add_argument("--timing-variant", default=make_config("default").ac.reward_source, choices=list(VARIANTS),
                    help="the variant timed [the config's default reward source]")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--updates", type=int, default=3, help="WM and AC updates per block [3]")
    ap.add_argument("--steps", type=int, default=200, help="policy steps per block [200]")
    ap.add_argument("--no-check", action="store_true", help="timing only")
    ap.add_argument("--no-timing", action="store_true", help="agreement check only")
    args = ap.parse_args()
    sizes = [s for s in args.sizes.split(",") if s]
    variants = [s for s in args.variants.split(",") if s]
    if any(s not in SIZES for s in sizes) or any(v not in VARIANTS for v in variants) or args.rounds < 1:
        raise SystemExit(f"torch_anchor.py: sizes among {', '.join(SIZES)}, variants among {', '.join(VARIANTS)}, "
                         f"rounds >= 1")
    print(f"torch {torch.__version__}, numpy {np.__version__}, OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}")
    bad = []
    for size in sizes:
        if not args.no_check:
            for variant in variants:
                lines, fig = check(size, variant)
                print("\n".join(lines), flush=True)
                bad += [f"size {size}, {variant}: {f}" for f in failures(fig)]
        if not args.no_timing:
            print("\n".join(timing(size, args.rounds, args.updates, args.steps, args.timing_variant)), flush=True)
    if bad:
        print(f"torch_anchor.py: {len(bad)} agreement figure(s) above {TOLERANCE:g}:\n  " + "\n  ".join(bad),
              file=sys.stderr)
        sys.exit(1)
    if not args.no_check:
        print(f"agreement: every figure within {TOLERANCE:g}")


if __name__ == "__main__":
    main()
