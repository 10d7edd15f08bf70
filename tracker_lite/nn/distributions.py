"""Distributions with hand-written backward passes: the discrete latent, KL balancing, the
actor's truncated normal (re-exported from `truncnorm.py`) and unit-variance Gaussian losses.

Discrete latent (dreamerv2.md 1.4): logits (..., G, K), G groups of K classes, independent over
groups. Sampling is one-hot with straight-through gradients, z = onehot + p - sg(p): the forward
value is exactly the one-hot, the backward pass uses the softmax Jacobian,
    dl = p * (dz - sum_k p_k dz_k)                    (per group)
With uniform mixing eps, p = (1 - eps) softmax(l) + eps / K and dl gets a factor (1 - eps).

KL (section 2), per group KL(q || p) = sum_k q_k (log q_k - log p_k), summed over groups:
    d/dl_prior = p - q ;   d/dl_post,j = q_j (log q_j - log p_j - KL_group)
Balanced loss: balance * max(mean KL(sg q || p), free) + (1 - balance) * max(mean KL(q || sg p), free),
free nats applied after averaging over all leading dims; below `free` a term has zero gradient.

Gaussian losses use unit variance and leave out the constant (D/2) log 2 pi: only its gradient
matters, and the logged value is then the half squared error.
"""
from __future__ import annotations

import numpy as np

from .truncnorm import (actor_mean, actor_dist_backward, actor_dist_forward, actor_entropy_backward,  # noqa: F401
                        actor_entropy_forward, actor_noise)


def _log_softmax(l: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(log softmax, softmax) over the last axis, sharing one exp."""
    z = l - l.max(axis=-1, keepdims=True)
    e = np.exp(z)
    tot = e.sum(axis=-1, keepdims=True)
    e /= tot
    z -= np.log(tot)
    return z, e


def _softmax(l: np.ndarray) -> np.ndarray:
    e = l - np.maximum.reduce(l, axis=-1, keepdims=True)
    np.exp(e, out=e)
    e /= np.add.reduce(e, axis=-1, keepdims=True)
    return e


def _softmax_vjp(s: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Vector-Jacobian product of softmax: s * (g - sum(s g)) over the last axis."""
    out = g - np.einsum("...k,...k->...", s, g)[..., None]
    out *= s
    return out


# --------------------------------------------------------------------------- discrete latent


def onehot_sample_forward(logits: np.ndarray, uniform: np.ndarray, unimix: float = 0.0
                          ) -> tuple[np.ndarray, np.ndarray, tuple]:
    """One-hot sample by inverse cdf: logits (..., G, K), uniform (..., G) in [0, 1) -> (sample, probs)."""
    if logits.ndim < 2 or np.shape(uniform) != logits.shape[:-1]:
        raise ValueError(f"onehot_sample_forward: logits must be (..., G, K) and uniform (..., G); "
                         f"got {logits.shape} and {np.shape(uniform)}")
    if not 0.0 <= unimix < 1.0:
        raise ValueError(f"onehot_sample_forward: unimix={unimix} must be in [0, 1)")
    K = logits.shape[-1]
    s = _softmax(logits)                          # (..., G, K)
    probs = s if unimix == 0.0 else (1.0 - unimix) * s + unimix / K
    cdf = np.cumsum(probs, axis=-1)
    k = np.add.reduce(cdf <= np.asarray(uniform)[..., None], axis=-1)   # first class whose cdf exceeds u
    np.minimum(k, K - 1, out=k)                   # rounding: cdf[-1] may fall just below 1
    return _eye(K, logits.dtype)[k], probs, (s, unimix)


_EYES: dict = {}


def _eye(K: int, dtype) -> np.ndarray:
    """The (K, K) identity, made once per size and dtype: row k is the one-hot of class k."""
    key = (K, np.dtype(dtype))
    if key not in _EYES:
        _EYES[key] = np.eye(K, dtype=dtype)
        _EYES[key].flags.writeable = False        # shared: indexing copies, nobody writes it
    return _EYES[key]


def onehot_sample_backward(cache: tuple, dsample: np.ndarray, dprobs: np.ndarray | None = None) -> np.ndarray:
    """Straight-through: d sample (and d probs, if probs were used) -> d logits, (..., G, K)."""
    s, unimix = cache
    g = dsample if dprobs is None else dsample + dprobs
    dl = _softmax_vjp(s, g)
    if unimix:
        dl *= (1.0 - unimix)
    return dl


# --------------------------------------------------------------------------- KL


def categorical_kl_forward(post_logits: np.ndarray, prior_logits: np.ndarray) -> tuple[np.ndarray, tuple]:
    """KL(post || prior) summed over groups: (..., G, K) twice -> (...,)."""
    if post_logits.shape != prior_logits.shape or post_logits.ndim < 2:
        raise ValueError(f"categorical_kl_forward: logits must share a shape (..., G, K); "
                         f"got {post_logits.shape} and {prior_logits.shape}")
    lq, q = _log_softmax(post_logits)
    lp, p = _log_softmax(prior_logits)
    diff = lq - lp                                # (..., G, K)
    kl_g = np.einsum("...k,...k->...", q, diff)   # (..., G)
    return kl_g.sum(axis=-1), (q, p, diff, kl_g)


def categorical_kl_backward(cache: tuple, dkl: np.ndarray, post: bool = True, prior: bool = True
                            ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """d KL (...,) -> (d post_logits, d prior_logits); pass post/prior=False for a stop-gradient."""
    q, p, diff, kl_g = cache
    g = np.asarray(dkl)
    g = g if g.ndim == 0 else g[..., None, None]  # a scalar scales every element alike
    dpost = dprior = None
    if post:
        dpost = diff - kl_g[..., None]
        dpost *= q
        dpost *= g
    if prior:
        dprior = p - q
        dprior *= g
    return dpost, dprior


def kl_balanced_forward(post_logits: np.ndarray, prior_logits: np.ndarray, balance: float = 0.8,
                        free_nats: float = 1.0) -> tuple[float, float, tuple]:
    """DreamerV2 KL balancing with free nats after averaging; returns (loss, mean KL, cache)."""
    if not 0.0 <= balance <= 1.0:
        raise ValueError(f"kl_balanced_forward: balance={balance} must be in [0, 1]")
    kl, c = categorical_kl_forward(post_logits, prior_logits)
    value = float(kl.mean())
    free = float(free_nats or 0.0)
    active = value > free                         # max(value, free) passes gradient only above free
    loss = value if active else free              # both terms have the same forward value
    return loss, value, (c, kl.size, active, balance)


def kl_balanced_backward(cache: tuple, dloss: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """d loss -> (d post_logits, d prior_logits): prior gets `balance`, posterior `1 - balance`."""
    c, n, active, balance = cache
    q = c[0]
    if not active:
        return np.zeros_like(q), np.zeros_like(q)
    w = dloss / n                                 # d mean / d element
    dpost, _ = categorical_kl_backward(c, np.asarray(w * (1.0 - balance), q.dtype), prior=False)
    _, dprior = categorical_kl_backward(c, np.asarray(w * balance, q.dtype), post=False)
    return dpost, dprior


# --------------------------------------------------------------------------- Gaussian


def gauss_nll_forward(pred: np.ndarray, target: np.ndarray, weight: np.ndarray | None = None
                      ) -> tuple[float, tuple]:
    """mean over leading dims of [weight *] 0.5 * sum_last (pred - target)^2 (no log 2 pi constant)."""
    if pred.shape != np.shape(target):
        raise ValueError(f"gauss_nll_forward: pred {pred.shape} and target {np.shape(target)} must match")
    if weight is not None and np.shape(weight) != pred.shape[:-1]:
        raise ValueError(f"gauss_nll_forward: weight must have shape {pred.shape[:-1]}, got {np.shape(weight)}")
    diff = pred - target                          # (..., D)
    per = 0.5 * np.einsum("...d,...d->...", diff, diff)
    n = per.size
    if weight is not None:
        per = per * weight
    return float(per.sum() / n), (diff, n, weight)


def gauss_nll_backward(cache: tuple, dloss: float = 1.0) -> np.ndarray:
    """d loss -> d pred = dloss * [weight *] (pred - target) / N."""
    diff, n, weight = cache
    d = diff * (dloss / n)
    if weight is not None:
        d *= np.asarray(weight, d.dtype)[..., None]
    return d
