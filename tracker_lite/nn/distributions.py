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
                        actor_entropy_forward, actor_entropy_of, actor_mean_backward, actor_mean_forward,
                        actor_noise, stack_steps)


# The class axis is short (K = 8 or 16) and the rows (batch x groups) many. NumPy pays a loop
# set-up per row for a reduction or broadcast over a short last axis, so these kernels work on a
# class-major copy (K, R): every pass then runs over the long row axis. One transposing copy in,
# one out, instead of a slow pass per reduction.


def _class_major(x: np.ndarray) -> np.ndarray:
    """(..., K) -> contiguous (K, R), R = prod(...)."""
    return np.ascontiguousarray(x.reshape(-1, x.shape[-1]).T)


def _row_major(xT: np.ndarray, shape: tuple, dtype=None) -> np.ndarray:
    """(K, R) -> contiguous (..., K) of `shape`."""
    return xT.T.astype(dtype or xT.dtype, order="C").reshape(shape)


def _softmax_T(lT: np.ndarray) -> np.ndarray:
    """Softmax over axis 0 of class-major logits (K, R)."""
    e = lT - np.maximum.reduce(lT, axis=0)
    np.exp(e, out=e)
    e /= np.add.reduce(e, axis=0)
    return e


def _log_softmax_T(lT: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(log softmax, softmax) over axis 0 of class-major logits (K, R), sharing one exp."""
    z = lT - np.maximum.reduce(lT, axis=0)
    e = np.exp(z)
    tot = np.add.reduce(e, axis=0)
    e /= tot
    z -= np.log(tot)
    return z, e


_EYES: dict = {}


def _eye(K: int, dtype) -> np.ndarray:
    """The (K, K) identity, made once per size and dtype: row k is the one-hot of class k."""
    key = (K, np.dtype(dtype))
    if key not in _EYES:
        _EYES[key] = np.eye(K, dtype=dtype)
        _EYES[key].flags.writeable = False        # shared: indexing copies, nobody writes it
    return _EYES[key]


def _cdf0(pT: np.ndarray) -> np.ndarray:
    """Cumulative sums over axis 0 of class-major (K, R), as one matmul with the (K, K) lower triangle of
    ones (NumPy's accumulate over the first axis runs element by element; K - 1 row additions cost
    K - 1 calls). BLAS may add in another order than left to right: the sums can differ from the
    sequential ones in the last bits, which moves a sample only when u falls that close to a boundary."""
    return np.matmul(_tri(pT.shape[0], pT.dtype), pT)


_TRIS: dict = {}


def _tri(K: int, dtype) -> np.ndarray:
    key = (K, np.dtype(dtype))
    if key not in _TRIS:
        _TRIS[key] = np.tril(np.ones((K, K), dtype))
        _TRIS[key].flags.writeable = False
    return _TRIS[key]


def _softmax(l: np.ndarray) -> np.ndarray:
    """Softmax over the last axis, (..., K)."""
    return _row_major(_softmax_T(_class_major(l)), l.shape)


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
    sT = _softmax_T(_class_major(logits))         # (K, R)
    pT = sT if unimix == 0.0 else (1.0 - unimix) * sT + unimix / K
    cdf = _cdf0(pT)                               # (K, R)
    # The sample is the first class whose cdf exceeds u: the number of classes k < K-1 with
    # cdf[k] <= u (so the last class when rounding leaves cdf[-1] just below u).
    k = np.add.reduce(np.less_equal(cdf[:-1], np.asarray(uniform).reshape(-1)), axis=0)   # (R,)
    sample = np.take(_eye(K, logits.dtype), k, axis=0).reshape(logits.shape)
    probs = pT.T.reshape(logits.shape)            # a view (..., G, K)
    return sample, probs, (sT, unimix)


def onehot_sample_backward(cache: tuple, dsample: np.ndarray, dprobs: np.ndarray | None = None) -> np.ndarray:
    """Straight-through: d sample (and d probs, if probs were used) -> d logits, (..., G, K).

    The softmax vector-Jacobian product, s * (g - sum(s g)), with a factor (1 - unimix).
    """
    sT, unimix = cache
    g = dsample if dprobs is None else dsample + dprobs
    gT = _class_major(g)
    dl = gT - np.add.reduce(sT * gT, axis=0)
    dl *= sT
    if unimix:
        dl *= (1.0 - unimix)
    return _row_major(dl, g.shape)


# --------------------------------------------------------------------------- KL


def categorical_kl_forward(post_logits: np.ndarray, prior_logits: np.ndarray) -> tuple[np.ndarray, tuple]:
    """KL(post || prior) summed over groups: (..., G, K) twice -> (...,)."""
    if post_logits.shape != prior_logits.shape or post_logits.ndim < 2:
        raise ValueError(f"categorical_kl_forward: logits must share a shape (..., G, K); "
                         f"got {post_logits.shape} and {prior_logits.shape}")
    lq, q = _log_softmax_T(_class_major(post_logits))   # (K, R) each
    lp, p = _log_softmax_T(_class_major(prior_logits))
    diff = lq - lp
    kl_g = np.add.reduce(q * diff, axis=0)        # (R,) = (..., G) flattened
    G = post_logits.shape[-2]
    kl = np.matmul(kl_g.reshape(-1, G), np.ones(G, kl_g.dtype))   # sum over the groups
    return kl.reshape(post_logits.shape[:-2]), (q, p, diff, kl_g, post_logits.shape)


def categorical_kl_backward(cache: tuple, dkl: np.ndarray, post: bool = True, prior: bool = True
                            ) -> tuple[np.ndarray | None, np.ndarray | None]:
    """d KL (...,) -> (d post_logits, d prior_logits); pass post/prior=False for a stop-gradient."""
    q, p, diff, kl_g, shape = cache
    g = np.asarray(dkl, q.dtype)
    if g.ndim:                                    # a scalar scales every element alike
        g = np.repeat(g.reshape(-1), shape[-2])   # (R,): each group gets its sample's dKL
    dpost = dprior = None
    if post:
        dpost = diff - kl_g
        dpost *= q
        dpost *= g
        dpost = _row_major(dpost, shape)
    if prior:
        dprior = p - q
        dprior *= g
        dprior = _row_major(dprior, shape)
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
    q, shape = c[0], c[-1]
    if not active:
        return np.zeros(shape, q.dtype), np.zeros(shape, q.dtype)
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
