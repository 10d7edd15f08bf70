"""Central-difference gradient checking in float64, used by the tests (and asserting, not printing).

Pattern: make a scalar loss L = sum(w_rand * f(x)) over fixed random weights, feed dy = w_rand
to the backward pass, and compare every analytic gradient with central differences of L.
"""
from __future__ import annotations

from typing import Callable

import numpy as np


def numerical_grad(f: Callable[[], float], x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """dL/dx by central differences; `f()` reads `x`, which is perturbed in place and restored."""
    if x.dtype != np.float64:
        raise TypeError(f"numerical_grad: x must be float64 for a meaningful check, got {x.dtype}")
    g = np.zeros_like(x)
    flat, gflat = x.reshape(-1), g.reshape(-1)
    if not np.shares_memory(flat, x):
        raise ValueError("numerical_grad: x must be contiguous so it can be perturbed in place")
    for i in range(flat.size):
        old = flat[i]
        flat[i] = old + eps
        fp = float(f())
        flat[i] = old - eps
        fm = float(f())
        flat[i] = old
        gflat[i] = (fp - fm) / (2 * eps)
    return g


def rel_error(a: np.ndarray, b: np.ndarray, floor: float = 1e-12) -> float:
    """||a - b|| / max(||a||, ||b||, floor): a norm-wise relative error, robust to zero entries."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if a.shape != b.shape:
        raise ValueError(f"rel_error: shapes differ {a.shape} vs {b.shape}")
    den = max(float(np.linalg.norm(a)), float(np.linalg.norm(b)), floor)
    return float(np.linalg.norm(a - b)) / den


def check_grads(f: Callable[[], float], arrays: dict[str, np.ndarray], analytic: dict[str, np.ndarray],
                tol: float = 1e-6, eps: float = 1e-6, floor: float = 1e-4) -> dict[str, float]:
    """Compare each analytic gradient with central differences; raise AssertionError above `tol`.

    `arrays` maps names to the float64 arrays `f` reads (perturbed in place); `analytic` maps the
    same names to their analytic gradients. Returns {name: relative error}.
    The error is relative to max(|analytic|, |numerical|, `floor`): central differences at
    eps = 1e-6 carry a round-off of about 1e-16 |f| / eps ~ 1e-10 in absolute terms, so a
    gradient whose whole norm is below ~1e-4 (a saturated softmax, say) is checked to an
    absolute 1e-10 instead of a relative 1e-6 that round-off alone can exceed. A wrong
    gradient of any size above 1e-9 still fails.
    """
    if arrays.keys() != analytic.keys():
        raise KeyError(f"check_grads: names differ {sorted(arrays)} vs {sorted(analytic)}")
    errs = {}
    for k, x in arrays.items():
        num = numerical_grad(f, x, eps)
        errs[k] = rel_error(analytic[k], num, floor)
    bad = {k: e for k, e in errs.items() if not e < tol}
    if bad:
        raise AssertionError(f"gradient check failed (tol {tol:g}): " +
                             ", ".join(f"{k}: rel error {e:.3g}" for k, e in bad.items()))
    return errs
