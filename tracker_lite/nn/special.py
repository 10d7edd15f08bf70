"""Float64 special functions NumPy lacks: erfc, the standard normal cdf and its inverse.

erfc(x), x >= 0, is evaluated from two expansions, each a fixed-depth rational function of x
times exp(-x^2), accurate to a few ulp where used:
  * x < 1.5: erf(x) = 2/sqrt(pi) exp(-x^2) sum_n 2^n x^(2n+1) / (1*3*...*(2n+1))   (all terms
             positive, so no cancellation), erfc = 1 - erf;
  * x >= 1.5: the continued fraction erfc(x) = exp(-x^2)/sqrt(pi) / (x + (1/2)/(x + 1/(x + (3/2)/(x + ...)))),
             evaluated bottom-up at a fixed depth.
Negative arguments use erfc(-x) = 2 - erfc(x). Both expansions are smooth, and the derivative
d/dx Phi(x) = phi(x) is used analytically, so central differences through these functions agree
with the analytic gradients (tests/nn/test_special.py compares against math.erfc).
Phi^-1 starts from Abramowitz & Stegun 26.2.23 (|error| < 4.5e-4) and polishes with two Halley
steps on Phi(x) - p, always on the lower tail (p <= 1/2) so that small probabilities keep their
relative precision.
"""
from __future__ import annotations

import numpy as np

_SQRT2 = np.sqrt(2.0)
_INV_SQRT_PI = 1.0 / np.sqrt(np.pi)
_INV_SQRT_2PI = 1.0 / np.sqrt(2.0 * np.pi)
_SERIES_TERMS = 32       # enough for x < 1.5 (last term < 1e-17 of the sum)
_CF_DEPTH = 90           # enough for x >= 1.5 (tested against math.erfc)
_SPLIT = 1.5


def _erf_series(x: np.ndarray) -> np.ndarray:
    x2 = 2.0 * x * x
    term = x.copy()
    total = x.copy()
    for n in range(1, _SERIES_TERMS):
        term *= x2
        term *= 1.0 / (2 * n + 1)
        total += term
    return 2.0 * _INV_SQRT_PI * np.exp(-x * x) * total


def _erfc_cf(x: np.ndarray) -> np.ndarray:
    f = x.copy()
    for k in range(_CF_DEPTH, 0, -1):
        np.divide(0.5 * k, f, out=f)
        f += x
    return _INV_SQRT_PI * np.exp(-x * x) / f


def erfc(x) -> np.ndarray:
    """Complementary error function in float64, elementwise."""
    x = np.asarray(x, np.float64)
    a = np.abs(x)
    out = np.empty_like(a)
    small = a < _SPLIT
    if small.any():
        out[small] = 1.0 - _erf_series(a[small])
    if (~small).any():
        out[~small] = _erfc_cf(a[~small])
    return np.where(x < 0, 2.0 - out, out)


def norm_pdf(x) -> np.ndarray:
    """Standard normal density phi(x), float64."""
    x = np.asarray(x, np.float64)
    return _INV_SQRT_2PI * np.exp(-0.5 * x * x)


def norm_cdf(x) -> np.ndarray:
    """Standard normal cdf Phi(x) = erfc(-x / sqrt 2) / 2, accurate in relative terms for x < 0."""
    return 0.5 * erfc(-np.asarray(x, np.float64) / _SQRT2)


def _lower_ppf(p: np.ndarray) -> np.ndarray:
    """Phi^-1(p) for 0 < p <= 1/2."""
    t = np.sqrt(-2.0 * np.log(p))
    x = -(t - (2.515517 + t * (0.802853 + t * 0.010328)) /
          (1.0 + t * (1.432788 + t * (0.189269 + t * 0.001308))))
    for _ in range(2):                            # Halley on f(x) = Phi(x) - p, f' = phi, f'' = -x phi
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
