"""Float64 special functions NumPy lacks: erfc, the standard normal cdf and its inverse.

erfc(x), x >= 0, is a Chebyshev expansion in y = 2t - 1, t = 2 / (2 + x):
    erfc(x) = t * exp(-x^2 + h(y)),   h(y) = sum_k c_k T_k(y)   (degree 24, Clenshaw)
(the shape of Numerical Recipes' `erfccheb`, but the coefficients are not copied: they are
fitted once, on first use, by least squares at 400 Chebyshev nodes to Python's own
`math.erfc`, with an asymptotic series where `math.erfc` underflows). exp(-x^2) is split
as exp(-xh^2) exp(-(x - xh)(x + xh)) with xh = x rounded to 12 bits, so large arguments
keep full relative precision. Relative error against math.erfc is < 1e-14 on [0, 26]
(tests/nn/test_nn_distributions.py). Negative arguments use erfc(-x) = 2 - erfc(x).
Everything is smooth and d/dx Phi(x) = phi(x) is used analytically, so central differences
through these functions agree with the analytic gradients.

Phi^-1 starts from Abramowitz & Stegun 26.2.23 (|error| < 4.5e-4) and polishes with two Halley
steps on Phi(x) - p, always on the lower tail (p <= 1/2) so that small probabilities keep their
relative precision.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.polynomial import chebyshev as _cheb

_SQRT2 = math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
_DEGREE = 24
_COEF: np.ndarray | None = None


def _erfcx_reference(z: float) -> float:
    """erfc(z) exp(z^2) from the standard library (asymptotic series for z > 8)."""
    if z > 8.0:
        s, term = 1.0, 1.0
        for n in range(1, 40):
            term *= -(2 * n - 1) / (2 * z * z)
            s += term
        return s / (z * math.sqrt(math.pi))
    zh = round(z * 4096.0) / 4096.0               # zh^2 is exact, (z - zh)(z + zh) is small
    return math.erfc(z) * math.exp(zh * zh) * math.exp((z - zh) * (z + zh))


def _coefficients() -> np.ndarray:
    """Fit h(y) = log(erfc(z) exp(z^2) / t) at Chebyshev nodes (cached after the first call)."""
    global _COEF
    if _COEF is None:
        n = 400
        y = np.cos(np.pi * (np.arange(n) + 0.5) / n)
        t = 0.5 * (y + 1.0)
        z = 2.0 / t - 2.0
        h = np.array([math.log(_erfcx_reference(zi) / ti) for zi, ti in zip(z, t)])
        _COEF = _cheb.chebfit(y, h, _DEGREE)
    return _COEF


def _erfc_pos(a: np.ndarray) -> np.ndarray:
    """erfc for a >= 0, float64."""
    c = _coefficients()
    t = 2.0 / (2.0 + a)
    y = 2.0 * t - 1.0
    y2 = 2.0 * y
    b1 = np.zeros_like(a)
    b2 = np.zeros_like(a)
    for ck in c[:0:-1]:                           # Clenshaw: b_k = 2y b_{k+1} - b_{k+2} + c_k
        b0 = y2 * b1
        b0 -= b2
        b0 += ck
        b1, b2 = b0, b1
    h = y * b1
    h -= b2
    h += c[0]
    ah = np.round(a * 4096.0) / 4096.0
    h -= (a - ah) * (a + ah)
    out = np.exp(h)
    out *= np.exp(-ah * ah)
    out *= t
    return out


def erfc(x) -> np.ndarray:
    """Complementary error function in float64, elementwise."""
    x = np.asarray(x, np.float64)
    out = _erfc_pos(np.abs(x))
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
