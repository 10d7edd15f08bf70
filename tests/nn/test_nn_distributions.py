"""Discrete latent, KL balancing, truncated-normal actor, Gaussian loss and special functions."""
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings, strategies as st

from tracker_lite.nn import distributions as D
from tracker_lite.nn.gradcheck import check_grads
from tracker_lite.nn.special import erfc, norm_cdf, norm_ppf
from hypothesis_profiles import examples

TOL = 1e-6
SETTINGS = settings(max_examples=examples(25), deadline=None)
lead_shapes = st.lists(st.integers(1, 3), min_size=0, max_size=2).map(tuple)
seeds = st.integers(0, 2**16)


# ------------------------------------------------------------------ special functions

def test_erfc_and_cdf_match_math_module():
    xs = np.concatenate([np.linspace(-6, 6, 1201), np.linspace(6, 26, 201)])
    ref = np.array([math.erfc(v) for v in xs])
    assert np.max(np.abs(erfc(xs) - ref) / ref) < 1e-14
    z = np.linspace(-20, 5, 501)
    ref = np.array([0.5 * math.erfc(-v / math.sqrt(2)) for v in z])
    assert np.max(np.abs(norm_cdf(z) - ref) / ref) < 1e-14


def test_ppf_inverts_cdf_down_to_tiny_tails():
    p = np.concatenate([np.logspace(-300, -1, 300), np.linspace(0.01, 0.99, 99)])
    x = norm_ppf(p)
    assert np.max(np.abs(norm_cdf(x) - p) / np.minimum(p, 1 - p)) < 1e-12
    with pytest.raises(ValueError):
        norm_ppf(np.array([0.0]))


# ------------------------------------------------------------------ straight-through categorical

@SETTINGS
@given(lead=lead_shapes, G=st.integers(1, 3), K=st.integers(2, 5), unimix=st.sampled_from([0.0, 0.01, 0.3]),
       with_dprobs=st.booleans(), seed=seeds)
def test_onehot_straight_through_gradient(lead, G, K, unimix, with_dprobs, seed):
    rng = np.random.default_rng(seed)
    logits = rng.standard_normal(lead + (G, K)) * 2
    u = rng.random(lead + (G,))
    sample, probs, cache = D.onehot_sample_forward(logits, u, unimix)
    assert np.all(sample.sum(-1) == 1) and set(np.unique(sample)) <= {0.0, 1.0}
    ws, wp = rng.standard_normal(sample.shape), rng.standard_normal(sample.shape)
    # the straight-through surrogate z = onehot + p - sg(p) has the gradient of sum(ws * p)
    def surrogate():
        _, pr, _ = D.onehot_sample_forward(logits, u, unimix)
        return np.sum(ws * pr) + (np.sum(wp * pr) if with_dprobs else 0.0)
    dl = D.onehot_sample_backward(cache, ws, wp if with_dprobs else None)
    check_grads(surrogate, {"logits": logits}, {"logits": dl}, tol=TOL)


def test_onehot_sample_frequencies_follow_probs():
    rng = np.random.default_rng(0)
    logits = np.array([[0.0, 1.0, -1.0, 2.0]])
    n = 40000
    sample, probs, _ = D.onehot_sample_forward(np.repeat(logits[None], n, 0), rng.random((n, 1)))
    freq = sample.mean(0)[0]
    assert np.max(np.abs(freq - probs[0, 0])) < 0.01
    s, p, _ = D.onehot_sample_forward(logits, np.array([0.999999999]), unimix=0.5)
    np.testing.assert_allclose(p.sum(-1), 1.0)
    assert p.min() >= 0.5 / 4 - 1e-12 and s[0, 3] == 1.0


# ------------------------------------------------------------------ KL

@SETTINGS
@given(lead=lead_shapes, G=st.integers(1, 3), K=st.integers(2, 5), seed=seeds)
def test_categorical_kl_gradient(lead, G, K, seed):
    rng = np.random.default_rng(seed)
    q, p = rng.standard_normal(lead + (G, K)), rng.standard_normal(lead + (G, K))
    kl, c = D.categorical_kl_forward(q, p)
    assert kl.shape == lead and np.all(kl >= -1e-12)
    w = rng.standard_normal(kl.shape)
    dq, dp = D.categorical_kl_backward(c, w)
    check_grads(lambda: np.sum(w * D.categorical_kl_forward(q, p)[0]), {"post": q, "prior": p},
                {"post": dq, "prior": dp}, tol=TOL)


def test_categorical_kl_value():
    q, p = np.log(np.array([[0.5, 0.5]])), np.log(np.array([[0.9, 0.1]]))
    kl, _ = D.categorical_kl_forward(q, p)
    assert kl == pytest.approx(0.5 * math.log(0.5 / 0.9) + 0.5 * math.log(0.5 / 0.1), rel=1e-12)


@SETTINGS
@given(lead=st.lists(st.integers(1, 3), min_size=1, max_size=2).map(tuple), G=st.integers(1, 3),
       K=st.integers(2, 4), balance=st.sampled_from([0.0, 0.8, 1.0]),
       free=st.sampled_from(["off", "below", "above"]), seed=seeds)
def test_kl_balanced_gradients(lead, G, K, balance, free, seed):
    rng = np.random.default_rng(seed)
    q, p = 2 * rng.standard_normal(lead + (G, K)), 2 * rng.standard_normal(lead + (G, K))
    value0 = float(D.categorical_kl_forward(q, p)[0].mean())
    assume(value0 > 1e-3)
    free_nats = {"off": 0.0, "below": 0.5 * value0, "above": 2.0 * value0}[free]
    loss, value, c = D.kl_balanced_forward(q, p, balance, free_nats)
    assert value == pytest.approx(value0, rel=1e-12)
    assert loss == pytest.approx(max(value0, free_nats), rel=1e-12)
    dq, dp = D.kl_balanced_backward(c, 1.7)
    f = lambda: 1.7 * D.kl_balanced_forward(q, p, balance, free_nats)[0]
    if free == "above":                           # below the free nats: no gradient at all
        assert np.all(dq == 0) and np.all(dp == 0)
        return
    # each term is the full KL gradient scaled by its weight (the other side is stop-gradient)
    num_q = {"post": q}
    if balance < 1:
        check_grads(f, num_q, {"post": dq / (1 - balance)}, tol=TOL)
    else:
        assert np.all(dq == 0)
    if balance > 0:
        check_grads(f, {"prior": p}, {"prior": dp / balance}, tol=TOL)
    else:
        assert np.all(dp == 0)


# ------------------------------------------------------------------ truncated-normal actor

raw_strategy = st.tuples(lead_shapes, st.integers(1, 3), seeds, st.floats(0.5, 3.0))


def _raw(rng, lead, m, scale):
    return rng.standard_normal(lead + (2 * m,)) * scale


@SETTINGS
@given(args=raw_strategy)
def test_actor_sample_gradient(args):
    lead, m, seed, scale = args
    rng = np.random.default_rng(seed)
    raw = _raw(rng, lead, m, scale)
    u = rng.uniform(0.001, 0.999, lead + (m,))
    a, c = D.actor_dist_forward(raw, u)
    assert np.all(np.abs(a) < 1)
    assume(np.all(np.abs(a) < 1 - 1e-4))          # the clip is straight-through: stay off it
    w = rng.standard_normal(a.shape)
    check_grads(lambda: np.sum(w * D.actor_dist_forward(raw, u)[0]), {"raw": raw},
                {"raw": D.actor_dist_backward(c, w)}, tol=TOL)


@SETTINGS
@given(args=raw_strategy)
def test_actor_entropy_gradient(args):
    lead, m, seed, scale = args
    rng = np.random.default_rng(seed)
    raw = _raw(rng, lead, m, scale)
    ent, c = D.actor_entropy_forward(raw)
    w = rng.standard_normal(ent.shape)
    check_grads(lambda: np.sum(w * D.actor_entropy_forward(raw)[0]), {"raw": raw},
                {"raw": D.actor_entropy_backward(c, w)}, tol=TOL)


def _log_density(raw: np.ndarray, a: np.ndarray) -> np.ndarray:
    """log pi(a | raw) of one action dim, written from the module's definitions: raw (1, 2), a (n, 1) -> (n,)."""
    mu, sigma = math.tanh(raw[0, 0]), 2.0 / (1.0 + math.exp(-raw[0, 1] / 2)) + 0.1
    cdf = lambda x: 0.5 * math.erfc(-x / math.sqrt(2))
    Z = cdf((1 - mu) / sigma) - cdf((-1 - mu) / sigma)
    y = (a[:, 0] - mu) / sigma
    return -0.5 * y * y - 0.5 * math.log(2 * math.pi) - math.log(sigma) - math.log(Z)


@pytest.mark.parametrize("raw", [[0.3, -0.5], [2.5, -4.0], [-1.0, 3.0]])
def test_actor_density_entropy_and_samples_agree(raw):
    raw = np.array([raw])
    xs = np.linspace(-1, 1, 100001)[:, None]
    lp = _log_density(raw, xs)
    dens, dx = np.exp(lp), xs[1, 0] - xs[0, 0]
    trap = lambda f: float((f[1:] + f[:-1]).sum() * dx / 2)
    assert trap(dens) == pytest.approx(1.0, abs=1e-6)
    assert trap(-dens * lp) == pytest.approx(float(D.actor_entropy_forward(raw)[0][0]), abs=1e-5)
    u = np.random.default_rng(0).random((100000, 1))
    s, _ = D.actor_dist_forward(np.repeat(raw, len(u), 0), u)
    assert float(s.mean()) == pytest.approx(trap(xs[:, 0] * dens), abs=0.01)
    assert np.all(np.abs(s) <= 1 - 1e-6)


def test_actor_noise_and_dtype():
    raw = np.array([[0.5, -0.2, 0.1, 3.0]], np.float32)
    u = D.actor_noise(np.random.default_rng(0), (1, 2))
    assert u.shape == (1, 2) and np.all((u >= 0) & (u < 1))
    a, c = D.actor_dist_forward(raw, u)
    assert a.dtype == np.float32 and D.actor_dist_backward(c, np.ones_like(a)).dtype == np.float32
    with pytest.raises(ValueError, match="2m"):
        D.actor_entropy_forward(np.zeros((1, 3)))


def test_actor_extreme_params_are_finite():
    raw = np.array([[30.0, -30.0, 30.0, 30.0, -30.0, -30.0]])        # mu = +-1 exactly, sigma at both ends
    u = np.array([[0.0, 0.5, 0.999999]])
    a, c = D.actor_dist_forward(raw, u)
    ent, ce = D.actor_entropy_forward(raw)
    for arr in (a, D.actor_dist_backward(c, np.ones_like(a)), ent, D.actor_entropy_backward(ce, np.ones(1))):
        assert np.all(np.isfinite(arr))


# ------------------------------------------------------------------ Gaussian

@SETTINGS
@given(lead=st.lists(st.integers(1, 3), min_size=1, max_size=2).map(tuple), d=st.integers(1, 4),
       weighted=st.booleans(), seed=seeds)
def test_gauss_nll_gradient_and_value(lead, d, weighted, seed):
    rng = np.random.default_rng(seed)
    pred, target = rng.standard_normal(lead + (d,)), rng.standard_normal(lead + (d,))
    weight = rng.random(lead) if weighted else None
    loss, c = D.gauss_nll_forward(pred, target, weight)
    per = 0.5 * ((pred - target) ** 2).sum(-1)
    assert loss == pytest.approx(float(np.mean(per * (weight if weighted else 1.0))), rel=1e-12)
    check_grads(lambda: 0.7 * D.gauss_nll_forward(pred, target, weight)[0], {"pred": pred},
                {"pred": D.gauss_nll_backward(c, 0.7)}, tol=TOL)


@SETTINGS
@given(st.integers(0, 2**31 - 1), st.floats(-3.0, 3.0), st.floats(-4.0, 4.0))
def test_actor_mean_backward_matches_finite_differences(seed, m_shift, s_shift):
    """The residual controller imagines with the mean action: its gradient by (mean_raw, std_raw)."""
    rng = np.random.default_rng(seed)
    raw = np.concatenate([rng.normal(size=(4, 2)) + m_shift, rng.normal(size=(4, 2)) + s_shift], axis=-1)
    w = rng.normal(size=(4, 2))
    mean, cache = D.actor_mean_forward(raw)
    assume(np.all(np.abs(mean) < D.CLIP if hasattr(D, "CLIP") else np.abs(mean) < 1 - 1e-6))
    check_grads(lambda: float(np.sum(w * D.actor_mean_forward(raw)[0])), {"raw": raw},
                {"raw": D.actor_mean_backward(cache, w)}, tol=TOL)
    np.testing.assert_array_equal(mean, D.actor_mean(raw))


def test_actor_mean_is_zero_at_zero_mean_raw():
    raw = np.concatenate([np.zeros((3, 2)), np.random.default_rng(0).normal(size=(3, 2))], axis=-1).astype(np.float32)
    assert np.all(D.actor_mean_forward(raw)[0] == 0.0)
