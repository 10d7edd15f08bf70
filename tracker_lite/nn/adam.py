"""Adam over a parameter tree, with global-norm clipping and decoupled weight decay (dreamerv2.md section 4).

One optimiser owns one parameter tree (world model, actor or critic). Per step:
  1. g_norm = sqrt(sum over all leaves of sum(g^2))   (logged unclipped, as DreamerV2 does)
  2. g <- g * min(1, clip / g_norm)                    (global norm: the direction is kept)
  3. theta <- theta * (1 - weight_decay)               (decoupled, not scaled by lr: DreamerV2's convention)
  4. m <- b1 m + (1-b1) g ; v <- b2 v + (1-b2) g^2 ; t <- t + 1
     theta <- theta - lr * m_hat / (sqrt(v_hat) + eps), m_hat = m/(1-b1^t), v_hat = v/(1-b2^t)
Step 4 is the textbook bias-corrected form (DayDreamer's); TF's "epsilon-hat" form used by
DreamerV2 differs only in where eps enters. A non-finite gradient norm raises (DreamerV2's
check_numerics) and leaves parameters and state untouched.
"""
from __future__ import annotations

import math

import numpy as np

from .tree import flatten, zeros_like


def adam_init(params: dict) -> dict:
    """Zero first and second moments keyed like `params`, step count t = 0."""
    return {"m": zeros_like(params), "v": zeros_like(params), "t": 0}


def global_norm(grads: dict) -> float:
    """sqrt of the sum of squares of every leaf, accumulated in float64."""
    total = 0.0
    for g in flatten(grads).values():
        g2 = g.reshape(-1)
        total += float(np.dot(g2, g2))
    return math.sqrt(total)


def adam_update(params: dict, grads: dict, state: dict, lr: float, eps: float = 1e-5,
                clip: float | None = 100.0, weight_decay: float = 0.0,
                b1: float = 0.9, b2: float = 0.999) -> dict:
    """One Adam step, updating `params` and `state` in place; returns {"grad_norm", "clip_scale"}."""
    fp, fg = flatten(params), flatten(grads)
    fm, fv = flatten(state["m"]), flatten(state["v"])
    if fp.keys() != fg.keys():
        missing, extra = sorted(fp.keys() - fg.keys()), sorted(fg.keys() - fp.keys())
        raise KeyError(f"adam_update: grads must be keyed like params; missing {missing}, unexpected {extra}")
    for k, p in fp.items():
        if fg[k].shape != p.shape:
            raise ValueError(f"adam_update: grad {k!r} has shape {fg[k].shape}, param has {p.shape}")
    norm = global_norm(grads)
    if not math.isfinite(norm):
        bad = [k for k, g in fg.items() if not np.all(np.isfinite(g))]
        raise FloatingPointError(f"adam_update: non-finite gradient in {bad[:5]}; step skipped")
    scale = 1.0 if (clip is None or clip <= 0 or norm <= clip) else clip / norm
    t = int(state["t"]) + 1
    step = lr * math.sqrt(1.0 - b2 ** t) / (1.0 - b1 ** t)   # bias corrections folded into lr
    eps_hat = eps * math.sqrt(1.0 - b2 ** t)                # so that (sqrt(v_hat) + eps) is exact
    for k, p in fp.items():
        g = fg[k] if scale == 1.0 else fg[k] * scale
        m, v = fm[k], fv[k]
        m *= b1
        m += (1.0 - b1) * g
        v *= b2
        v += (1.0 - b2) * np.square(g)
        if weight_decay:
            p *= (1.0 - weight_decay)
        denom = np.sqrt(v)
        denom += eps_hat
        p -= step * (m / denom)
    state["t"] = t
    return {"grad_norm": norm, "clip_scale": scale}
