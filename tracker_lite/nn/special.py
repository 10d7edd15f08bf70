"""Float64 special functions NumPy lacks: erfc, the standard normal cdf and its inverse.

erfc maps Python's own `math.erfc` over the array. The actor's arrays are small (one control
step: 2 values; one imagined step: 2 x starts), and there a per-element call of the C library
function costs less than the two dozen whole-array NumPy passes a vectorised series needs, with
full float64 precision and full relative precision deep in the tail. Everything is smooth and
d/dx Phi(x) = phi(x) is used analytically, so central differences through these functions agree
with the analytic gradients.

Phi^-1 starts from Acklam's rational approximation (|relative error| < 1.15e-9) and polishes
with Halley steps on Phi(x) - p, always on the lower tail (p <= 1/2) so that small probabilities
keep their relative precision.
"""
from __future__ import annotations

import math

import numpy as np

_SQRT2 = math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)


_CHUNK = 1024                                     # elements per C-level pass (about 0.1 ms)


def erfc(x) -> np.ndarray:
    """Complementary error function in float64, elementwise.

    A pass of `map(math.erfc, ...)` holds the GIL from start to end, so large arrays (the entropy
    over all imagined steps) go in chunks: the collector thread gets its turn between them.
    """
    x = np.asarray(x, np.float64)
    flat = x.ravel().tolist()
    if len(flat) <= _CHUNK:
        return np.fromiter(map(math.erfc, flat), np.float64, count=len(flat)).reshape(x.shape)
    out = np.empty(len(flat))
    for i in range(0, len(flat), _CHUNK):
        part = flat[i:i + _CHUNK]
        out[i:i + len(part)] = np.fromiter(map(math.erfc, part), np.float64, count=len(part))
    return out.reshape(x.shape)


def norm_pdf(x) -> np.ndarray:
    """Standard normal density phi(x), float64."""
    x = np.asarray(x, np.float64)
    return _INV_SQRT_2PI * np.exp(-0.5 * x * x)


def norm_cdf(x) -> np.ndarray:
    """Standard normal cdf Phi(x) = erfc(-x / sqrt 2) / 2, accurate in relative terms for x < 0."""
    return 0.5 * erfc(-np.asarray(x, np.float64) / _SQRT2)


# Acklam's rational approximations of Phi^-1, lowest power first; |relative error| < 1.15e-9 over (0, 1/2].
_P_LOW = 0.02425
_COEF = np.zeros((12, 4))
_COEF[:6, 0] = [2.506628277459239e+00, -3.066479806614716e+01, 1.383577518672690e+02,      # central: numerator / q
                -2.759285104469687e+02, 2.209460984245205e+02, -3.969683028665376e+01]
_COEF[:6, 1] = [1.0, -1.328068155288572e+01, 6.680131188771972e+01, -1.556989798598866e+02,  # central: denominator
                1.615858368580409e+02, -5.447609879822406e+01]
_COEF[6:, 2] = [2.938163982698783e+00, 4.374664141464968e+00, -2.549732539343734e+00,       # tail: numerator
                -2.400758277161838e+00, -3.223964580411365e-01, -7.784894002430293e-03]
_COEF[6:11, 3] = [1.0, 3.754408661907416e+00, 2.445134137142996e+00, 3.224671290700398e-01,  # tail: denominator
                  7.784695709041462e-03]
_COEF.flags.writeable = False
_COEF_T = np.ascontiguousarray(_COEF.T)           # (4, 12)
_COEF_T.flags.writeable = False


def _lower_ppf(p: np.ndarray, steps: int = 1) -> np.ndarray:
    """Phi^-1(p) for 0 < p <= 1/2, float64: Acklam's approximation (|relative error| < 1.15e-9, below
    float32's resolution) and `steps` Halley steps (one brings it to round-off).

    Both of Acklam's regions are evaluated for every element, their powers as the rows of one
    (12, n) array, and all four polynomials are one matmul with the coefficient table: at the
    actor's sizes a Horner scheme's twenty passes would cost more than the arithmetic, and rows
    (not columns) keep each pass contiguous.
    """
    p = np.asarray(p, np.float64)
    flat = p.reshape(-1)
    V = np.empty((12, flat.size))
    V[0] = 1.0
    q = np.maximum(flat, _P_LOW)                  # the central form only where it is used (its denominator
    q -= 0.5                                      # has a root just below p = 0: no division by zero elsewhere)
    np.multiply(q, q, out=V[1])                   # central: powers of r = (p - 1/2)^2
    V[6] = 1.0
    t = V[7]
    np.log(flat, out=t)
    t *= -2.0
    np.sqrt(t, out=t)                             # tail: powers of t = sqrt(-2 log p)
    for k in range(2, 6):
        np.multiply(V[k - 1], V[1], out=V[k])
        np.multiply(V[5 + k], t, out=V[6 + k])
    nd = np.matmul(_COEF_T, V)                    # (4, n): central num, den, tail num, den
    central = nd[0] / nd[1]
    central *= q
    x = nd[2] / nd[3]
    np.copyto(x, central, where=flat >= _P_LOW)
    x = x.reshape(p.shape)
    for _ in range(steps):                        # Halley on f(x) = Phi(x) - p, f' = phi, f'' = -x phi
        w = (norm_cdf(x) - p) / norm_pdf(x)
        x = x - w / (1.0 + 0.5 * x * w)
    return x


def norm_ppf(p) -> np.ndarray:
    """Inverse standard normal cdf for p in (0, 1), float64; uses the lower tail for accuracy."""
    p = np.asarray(p, np.float64)
    if np.any(~(p > 0)) or np.any(~(p < 1)):
        raise ValueError("norm_ppf: probabilities must lie strictly inside (0, 1)")
    lower = p <= 0.5
    q = np.where(lower, p, 1.0 - p)
    x = _lower_ppf(q)
    return np.where(lower, x, -x)
