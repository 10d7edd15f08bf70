"""Float64 special functions NumPy lacks: erfc, the standard normal cdf and its inverse.

erfc maps Python's own `math.erfc` over the array. The actor's arrays are small (one control
step: 2 values; one imagined step: 2 x starts), and there a per-element call of the C library
function costs less than the two dozen whole-array NumPy passes a vectorised series needs, with
full float64 precision and full relative precision deep in the tail. Everything is smooth and
d/dx Phi(x) = phi(x) is used analytically, so central differences through these functions agree
with the analytic gradients.

Phi^-1 starts from Abramowitz & Stegun 26.2.23 (|error| < 4.5e-4) and polishes with two Halley
steps on Phi(x) - p, always on the lower tail (p <= 1/2) so that small probabilities keep their
relative precision.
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


def _lower_ppf(p: np.ndarray, steps: int = 2) -> np.ndarray:
    """Phi^-1(p) for 0 < p <= 1/2; `steps` Halley steps (one leaves |error| < 2e-9 where p > 1e-90, two round-off)."""
    t = np.sqrt(-2.0 * np.log(p))
    x = -(t - (2.515517 + t * (0.802853 + t * 0.010328)) /
          (1.0 + t * (1.432788 + t * (0.189269 + t * 0.001308))))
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
