"""DreamerV2's actor distribution: a truncated normal on [-1, 1], with analytic gradients.

raw (..., 2m) = [m_raw, s_raw]:  mu = tanh(m_raw),  sigma = 2 sigmoid(s_raw / 2) + 0.1 in (0.1, 2.1).
With alpha = (-1 - mu)/sigma, beta = (1 - mu)/sigma, Z = Phi(beta) - Phi(alpha) (Z >~ 0.33 here):
  * sample (reparameterised by caller noise u ~ U[0, 1)):  xi = Phi^-1(Phi(alpha) + u Z),
    a = mu + sigma xi, then clipped to [-1 + 1e-6, 1 - 1e-6] straight-through (DreamerV2);
    at fixed u, da/dmu = 1 - [(1-u) phi(alpha) + u phi(beta)] / phi(xi),
               da/dsigma = xi - [(1-u) alpha phi(alpha) + u beta phi(beta)] / phi(xi)
    (implicit differentiation of Phi(xi) = (1-u) Phi(alpha) + u Phi(beta); the ratios are
    formed as exp((xi^2 - x^2)/2) so they never divide two underflowed numbers);
  * entropy:  sum_i log(sqrt(2 pi e) sigma Z) + (alpha phi(alpha) - beta phi(beta)) / (2 Z).
All of it is computed in float64 (special functions in `special.py`); results are returned in
the dtype of `raw`. The inverse cdf is always taken on the lower tail (by the symmetry
1 - Phi(alpha) - uZ = Phi(-beta) + (1-u)Z) so samples near +1 keep full precision.
"""
from __future__ import annotations

import numpy as np

from .special import _lower_ppf, norm_cdf, norm_pdf

MIN_STD = 0.1
CLIP = 1.0 - 1e-6
_HALF_LOG_2PI = 0.5 * np.log(2.0 * np.pi)
_HALF_LOG_2PIE = 0.5 * np.log(2.0 * np.pi * np.e)


def _split(raw: np.ndarray, where: str) -> tuple[np.ndarray, np.ndarray]:
    if raw.ndim < 1 or raw.shape[-1] % 2:
        raise ValueError(f"{where}: raw must be (..., 2m) = [mean_raw, std_raw], got shape {raw.shape}")
    m = raw.shape[-1] // 2
    raw = np.asarray(raw, np.float64)
    return raw[..., :m], raw[..., m:]


def _stats(raw: np.ndarray, where: str) -> dict:
    """mu, sigma and the truncation terms, float64, (..., m) each."""
    m_raw, s_raw = _split(raw, where)
    mu = np.tanh(m_raw)
    sg = 0.5 * (1.0 + np.tanh(0.25 * s_raw))      # sigmoid(s_raw / 2)
    sigma = 2.0 * sg + MIN_STD
    alpha = (-1.0 - mu) / sigma
    beta = (1.0 - mu) / sigma
    cdf_a, sf_b = norm_cdf(np.stack([alpha, -beta]))   # Phi(alpha) and 1 - Phi(beta): both lower tails
    Z = 1.0 - cdf_a - sf_b
    return dict(mu=mu, sg=sg, sigma=sigma, alpha=alpha, beta=beta, cdf_a=cdf_a, sf_b=sf_b, Z=Z,
                phi_a=norm_pdf(alpha), phi_b=norm_pdf(beta), dtype=np.asarray(raw).dtype)


def _to_raw(st: dict, dmu: np.ndarray, dsigma: np.ndarray) -> np.ndarray:
    """Chain d/dmu, d/dsigma (..., m) to d/draw (..., 2m) through tanh and the sigmoid."""
    dm = dmu * (1.0 - st["mu"] ** 2)
    ds = dsigma * st["sg"] * (1.0 - st["sg"])     # dsigma/ds_raw = sg (1 - sg)
    return np.concatenate([dm, ds], axis=-1).astype(st["dtype"], copy=False)


def actor_noise(rng: np.random.Generator, shape) -> np.ndarray:
    """Uniform noise in [0, 1) of `shape` (..., m), float64, for `actor_dist_forward`."""
    return rng.random(shape)


def actor_mean(raw: np.ndarray) -> np.ndarray:
    """Mean of the truncated normal, mu + sigma (phi(alpha) - phi(beta)) / Z, (..., m).

    Unlike the mode tanh(m), it moves inside [-1, 1] when a wide distribution presses against
    a bound, so it summarises what the sampled policy does on average.
    """
    st = _stats(raw, "actor_mean")
    mean = st["mu"] + st["sigma"] * (st["phi_a"] - st["phi_b"]) / st["Z"]
    return np.clip(mean, -CLIP, CLIP).astype(st["dtype"], copy=False)


def actor_dist_forward(raw: np.ndarray, noise: np.ndarray) -> tuple[np.ndarray, dict]:
    """Reparameterised truncated-normal sample in [-1, 1]: raw (..., 2m), noise (..., m) -> (..., m)."""
    st = _stats(raw, "actor_dist_forward")
    if np.shape(noise) != st["mu"].shape:
        raise ValueError(f"actor_dist_forward: noise has shape {np.shape(noise)}, expected {st['mu'].shape}")
    u = np.clip(np.asarray(noise, np.float64), 0.0, 1.0)
    lo = st["cdf_a"] + u * st["Z"]                # Phi(xi)
    hi = st["sf_b"] + (1.0 - u) * st["Z"]         # 1 - Phi(xi)
    lower = lo <= 0.5
    q = np.maximum(np.where(lower, lo, hi), 1e-300)
    xi = _lower_ppf(q)
    xi = np.where(lower, xi, -xi)
    xi = np.clip(xi, st["alpha"], st["beta"])
    a = st["mu"] + st["sigma"] * xi
    st.update(u=u, xi=xi)
    return np.clip(a, -CLIP, CLIP).astype(st["dtype"], copy=False), st


def actor_dist_backward(cache: dict, dsample: np.ndarray) -> np.ndarray:
    """d sample -> d raw at fixed noise (the clip is straight-through)."""
    st = cache
    u, xi, al, be = st["u"], st["xi"], st["alpha"], st["beta"]
    ra = (1.0 - u) * np.exp(0.5 * (xi * xi - al * al))   # (1-u) phi(alpha) / phi(xi)
    rb = u * np.exp(0.5 * (xi * xi - be * be))           # u phi(beta) / phi(xi)
    g = np.asarray(dsample, np.float64)
    dmu = g * (1.0 - ra - rb)
    dsigma = g * (xi - al * ra - be * rb)
    return _to_raw(st, dmu, dsigma)


def actor_entropy_forward(raw: np.ndarray) -> tuple[np.ndarray, dict]:
    """Analytic entropy summed over action dims: raw (..., 2m) -> (...,)."""
    st = _stats(raw, "actor_entropy_forward")
    N = st["alpha"] * st["phi_a"] - st["beta"] * st["phi_b"]
    ent = _HALF_LOG_2PIE + np.log(st["sigma"] * st["Z"]) + N / (2.0 * st["Z"])
    st["N"] = N
    return ent.sum(axis=-1).astype(st["dtype"], copy=False), st


def actor_entropy_backward(cache: dict, dent: np.ndarray) -> np.ndarray:
    """d entropy (...,) -> d raw (..., 2m), via dH/dalpha and dH/dbeta."""
    st = cache
    g = np.asarray(dent, np.float64)[..., None]
    Z, N, al, be, pa, pb, sigma = st["Z"], st["N"], st["alpha"], st["beta"], st["phi_a"], st["phi_b"], st["sigma"]
    H_a = -pa / Z + (1.0 - al * al) * pa / (2.0 * Z) + N * pa / (2.0 * Z * Z)
    H_b = pb / Z - (1.0 - be * be) * pb / (2.0 * Z) - N * pb / (2.0 * Z * Z)
    dmu = -(H_a + H_b) / sigma
    dsigma = 1.0 / sigma - (al * H_a + be * H_b) / sigma
    return _to_raw(st, g * dmu, g * dsigma)
