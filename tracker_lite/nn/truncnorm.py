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

from .special import _INV_SQRT_2PI, _lower_ppf, erfc

MIN_STD = 0.1
CLIP = 1.0 - 1e-6
_HALF_LOG_2PI = 0.5 * np.log(2.0 * np.pi)
_HALF_LOG_2PIE = 0.5 * np.log(2.0 * np.pi * np.e)


def _stats(raw: np.ndarray, where: str, phi: bool = True) -> dict:
    """mu, sigma and the truncation terms, float64, (..., m) each; the two bounds stacked as ab (2, ..., m).

    Both tanh (mu = tanh(m_raw), and sigmoid(s_raw / 2) = (1 + tanh(s_raw / 4)) / 2) run as one call,
    and both bounds share each later pass: the arrays are small, so the count of NumPy calls is the cost.
    The densities phi(alpha), phi(beta) only when asked (the sample does not need them).
    """
    raw = np.asarray(raw)
    if raw.ndim < 1 or raw.shape[-1] % 2:
        raise ValueError(f"{where}: raw must be (..., 2m) = [mean_raw, std_raw], got shape {raw.shape}")
    m = raw.shape[-1] // 2
    th = np.tanh(np.multiply(raw, _scales(m), dtype=np.float64))   # (..., 2m) = [mu, tanh(s_raw / 4)]
    mu, tq = th[..., :m], th[..., m:]
    sigma = tq + (1.0 + MIN_STD)                  # 2 sigmoid(s_raw / 2) + 0.1
    ab = np.subtract(_PM1.reshape((2,) + (1,) * mu.ndim), mu)
    ab /= sigma                                   # (2, ..., m): alpha, beta
    tails = erfc(ab * _TAIL.reshape((2,) + (1,) * mu.ndim))   # erfc(-alpha/sqrt2), erfc(beta/sqrt2)
    tails *= 0.5                                  # Phi(alpha) and 1 - Phi(beta): both lower tails
    Z = np.subtract(1.0, tails[0])
    Z -= tails[1]
    st = dict(mu=mu, tq=tq, sigma=sigma, ab=ab, alpha=ab[0], beta=ab[1], tails=tails, cdf_a=tails[0],
              sf_b=tails[1], Z=Z, dtype=raw.dtype)
    return _with_phi(st) if phi else st


def _with_phi(st: dict) -> dict:
    """Adds phi (2, ..., m) = the normal density at alpha and beta, and its two halves."""
    phi = st["ab"] * st["ab"]
    phi *= -0.5
    np.exp(phi, out=phi)
    phi *= _INV_SQRT_2PI                          # phi(alpha), phi(beta)
    st.update(phi=phi, phi_a=phi[0], phi_b=phi[1])
    return st


def stack_steps(caches: list[dict], axis: int) -> dict:
    """The statistics of per-step `actor_dist_forward` caches, each (N, m), stacked on a new `axis`
    (1: (N, H, m)): what `actor_entropy_forward` would compute again from the stacked raw outputs."""
    cat = lambda key, ax: np.stack([c[key] for c in caches], axis=ax)
    ab, tails = cat("ab", axis + 1), cat("tails", axis + 1)   # (2, N, H, m): the bound axis first
    st = dict(mu=cat("mu", axis), tq=cat("tq", axis), sigma=cat("sigma", axis), ab=ab, alpha=ab[0], beta=ab[1],
              tails=tails, cdf_a=tails[0], sf_b=tails[1], Z=cat("Z", axis), dtype=caches[0]["dtype"])
    return _with_phi(st)


_SCALES: dict = {}


def _scales(m: int) -> np.ndarray:
    """(2m,) = [1] * m + [0.25] * m: tanh(m_raw), tanh(s_raw / 4); made once per m."""
    if m not in _SCALES:
        _SCALES[m] = np.repeat([1.0, 0.25], m)
        _SCALES[m].flags.writeable = False
    return _SCALES[m]


_PM1 = np.array([-1.0, 1.0])
_TAIL = np.array([-1.0, 1.0]) / np.sqrt(2.0)


def _to_raw(st: dict, dmu: np.ndarray, dsigma: np.ndarray) -> np.ndarray:
    """Chain d/dmu, d/dsigma (..., m) to d/draw (..., 2m) through tanh and the sigmoid."""
    out = np.concatenate([dmu, dsigma], axis=-1)  # (..., 2m)
    m = dmu.shape[-1]
    tq = st["tq"]
    out[..., :m] *= 1.0 - st["mu"] ** 2
    out[..., m:] *= 0.25 * (1.0 - tq * tq)        # dsigma/ds_raw = sg (1 - sg), sg = (1 + tq) / 2
    return out.astype(st["dtype"], copy=False)


def actor_noise(rng: np.random.Generator, shape) -> np.ndarray:
    """Uniform noise in [0, 1) of `shape` (..., m), float64, for `actor_dist_forward`."""
    return rng.random(shape)


def actor_mean(raw: np.ndarray) -> np.ndarray:
    """Mean of the truncated normal, mu + sigma (phi(alpha) - phi(beta)) / Z, (..., m).

    Unlike the mode tanh(m), it moves inside [-1, 1] when a wide distribution presses against
    a bound, so it summarises what the sampled policy does on average.
    """
    return actor_mean_forward(raw)[0]


def actor_mean_forward(raw: np.ndarray) -> tuple[np.ndarray, dict]:
    """`actor_mean` and its cache (the statistics, usable by `stack_steps` and the entropy too)."""
    st = _stats(raw, "actor_mean")
    g = st["phi_a"] - st["phi_b"]
    g /= st["Z"]                                  # g = (phi(alpha) - phi(beta)) / Z
    mean = g * st["sigma"]
    mean += st["mu"]
    np.maximum(mean, -CLIP, out=mean)
    np.minimum(mean, CLIP, out=mean)
    st["g"] = g
    return mean.astype(st["dtype"], copy=False), st


def actor_mean_backward(cache: dict, dmean: np.ndarray) -> np.ndarray:
    """d mean -> d raw (the clip is straight-through). With g = (phi(alpha) - phi(beta)) / Z:

        d mean / d mu    = 1 + (alpha phi(alpha) - beta phi(beta)) / Z - g^2     (= Var / sigma^2)
        d mean / d sigma = g + (alpha^2 phi(alpha) - beta^2 phi(beta) + g (beta phi(beta) - alpha phi(alpha))) / Z
    """
    st = cache
    al, be, pa, pb, Z, g = st["alpha"], st["beta"], st["phi_a"], st["phi_b"], st["Z"], st["g"]
    d = np.asarray(dmean, np.float64)
    apa, bpb = al * pa, be * pb
    dmu = 1.0 + (apa - bpb) / Z - g * g
    dsigma = g + (al * apa - be * bpb + g * (bpb - apa)) / Z
    return _to_raw(st, dmu * d, dsigma * d)


def actor_dist_forward(raw: np.ndarray, noise: np.ndarray) -> tuple[np.ndarray, dict]:
    """Reparameterised truncated-normal sample in [-1, 1]: raw (..., 2m), noise (..., m) -> (..., m).

    The inverse cdf is Acklam's approximation for float32 raw (|relative xi error| < 1.15e-9, below
    float32's resolution) and one Halley step more for float64 (round-off), so float64 gradient checks
    see the exact inverse.
    """
    st = _stats(raw, "actor_dist_forward", phi=False)
    if np.shape(noise) != st["mu"].shape:
        raise ValueError(f"actor_dist_forward: noise has shape {np.shape(noise)}, expected {st['mu'].shape}")
    shape = st["mu"].shape
    uu = np.empty((2,) + shape)                   # (2, ..., m): weights of the lower and upper bound
    u = uu[1]
    np.maximum(noise, 0.0, out=u)
    np.minimum(u, 1.0, out=u)
    np.subtract(1.0, u, out=uu[0])
    lohi = uu[::-1] * st["Z"]                     # [u Z, (1-u) Z]
    lohi += st["tails"]                           # + [Phi(alpha), 1 - Phi(beta)]
    lo, hi = lohi                                 # Phi(xi), 1 - Phi(xi): lo + hi = 1
    upper = lo > hi                               # invert on the smaller tail, by symmetry on the upper side
    q = np.minimum(lo, hi)
    np.maximum(q, 1e-300, out=q)
    xi = _lower_ppf(q, 0 if st["dtype"] == np.float32 else 1)
    np.negative(xi, out=xi, where=upper)
    np.maximum(xi, st["alpha"], out=xi)
    np.minimum(xi, st["beta"], out=xi)
    a = xi * st["sigma"]
    a += st["mu"]
    np.maximum(a, -CLIP, out=a)
    np.minimum(a, CLIP, out=a)
    st.update(uu=uu, xi=xi)
    return a.astype(st["dtype"], copy=False), st


def actor_dist_backward(cache: dict, dsample: np.ndarray) -> np.ndarray:
    """d sample -> d raw at fixed noise (the clip is straight-through)."""
    st = cache
    xi, ab = st["xi"], st["ab"]
    r = xi * xi - ab * ab                         # (2, ..., m)
    r *= 0.5
    np.exp(r, out=r)
    r *= st["uu"]                                 # (1-u) phi(alpha) / phi(xi), u phi(beta) / phi(xi)
    g = np.asarray(dsample, np.float64)
    dmu = 1.0 - r[0] - r[1]
    dmu *= g
    r *= ab
    dsigma = xi - r[0] - r[1]
    dsigma *= g
    return _to_raw(st, dmu, dsigma)


def actor_entropy_forward(raw: np.ndarray) -> tuple[np.ndarray, dict]:
    """Analytic entropy summed over action dims: raw (..., 2m) -> (...,)."""
    return actor_entropy_of(_stats(raw, "actor_entropy_forward"))


def actor_entropy_of(st: dict) -> tuple[np.ndarray, dict]:
    """The entropy from the statistics `_stats` or `stack_steps` made, (..., m) -> (...,), and its cache."""
    N = st["alpha"] * st["phi_a"] - st["beta"] * st["phi_b"]
    ent = np.log(st["sigma"] * st["Z"])
    ent += N / (2.0 * st["Z"])
    st["N"] = N
    return (ent.sum(axis=-1) + _HALF_LOG_2PIE * ent.shape[-1]).astype(st["dtype"], copy=False), st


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
