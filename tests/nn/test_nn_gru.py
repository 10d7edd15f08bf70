"""DreamerV2 GRU: gradient checks of the step, the hand-written equations, init gate, dtypes."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from tracker_lite.nn.gradcheck import check_grads
from tracker_lite.nn.gru import gru_backward, gru_forward, gru_init, sigmoid
from tracker_lite.nn.layers import dense_forward, layernorm_forward
from tracker_lite.nn.tree import flatten, tree_astype
from hypothesis_profiles import examples

TOL = 1e-6
SETTINGS = settings(max_examples=examples(20), deadline=None)
dims = st.tuples(st.integers(1, 3), st.integers(1, 4), st.integers(1, 4))   # B, n_in, S


def _params64(rng, n_in, S):
    p = tree_astype(gru_init(rng, n_in, S), np.float64)
    p["dense"]["b"] += 0.3 * rng.standard_normal(3 * S)     # off the init point, so every path matters
    p["ln"]["g"] += 0.3 * rng.standard_normal(3 * S)
    p["ln"]["b"] += 0.3 * rng.standard_normal(3 * S)
    return p


def _named(p, g):
    return {f"p/{k}": v for k, v in flatten(p).items()}, {f"p/{k}": v for k, v in flatten(g).items()}


@SETTINGS
@given(d=dims, seed=st.integers(0, 2**16))
def test_gru_step_gradients(d, seed):
    B, n_in, S = d
    rng = np.random.default_rng(seed)
    p = _params64(rng, n_in, S)
    x, h = rng.standard_normal((B, n_in)), rng.standard_normal((B, S))
    y, cache = gru_forward(p, x, h)
    w = rng.standard_normal(y.shape)
    dx, dh, g = gru_backward(p, cache, w)
    pa, ga = _named(p, g)
    check_grads(lambda: np.sum(w * gru_forward(p, x, h)[0]), {"x": x, "h": h, **pa}, {"x": dx, "h": dh, **ga}, tol=TOL)


def test_gru_matches_hand_written_equations():
    rng = np.random.default_rng(4)
    p = _params64(rng, 3, 4)
    x, h = rng.standard_normal((2, 3)), rng.standard_normal((2, 4))
    q = np.concatenate([x, h], 1) @ p["dense"]["w"] + p["dense"]["b"]
    mu, var = q.mean(1, keepdims=True), q.var(1, keepdims=True)
    pn = p["ln"]["g"] * (q - mu) / np.sqrt(var + 1e-3) + p["ln"]["b"]
    r, cand, upd = pn[:, :4], pn[:, 4:8], pn[:, 8:]
    r = 1 / (1 + np.exp(-r))
    c = np.tanh(r * cand)
    u = 1 / (1 + np.exp(-(upd - 1)))
    np.testing.assert_allclose(gru_forward(p, x, h)[0], u * c + (1 - u) * h, rtol=1e-12)


def test_update_gate_is_about_027_at_init():
    rng = np.random.default_rng(0)
    S, n_in = 64, 32
    p = gru_init(rng, n_in, S)
    x = rng.standard_normal((256, n_in)).astype(np.float32)
    h = np.zeros((256, S), np.float32)
    q, _ = dense_forward(p["dense"], np.concatenate([x, h], 1))
    pn, _ = layernorm_forward(p["ln"], q)
    u = sigmoid(pn[:, 2 * S:] - 1)
    assert abs(np.median(u) - 0.2689) < 0.02, np.median(u)
    assert p["dense"]["w"].shape == (n_in + S, 3 * S) and p["dense"]["w"].dtype == np.float32


def test_float32_in_float32_out():
    rng = np.random.default_rng(0)
    p = gru_init(rng, 3, 4)
    x = rng.standard_normal((2, 3)).astype(np.float32)
    h, cache = gru_forward(p, x, np.zeros((2, 4), np.float32))
    dx, dh, g = gru_backward(p, cache, np.ones_like(h))
    assert h.dtype == dx.dtype == dh.dtype == np.float32
    assert all(v.dtype == np.float32 for v in flatten(g).values())


def test_wrong_state_shape_is_refused():
    p = gru_init(np.random.default_rng(0), 3, 4)
    with pytest.raises(ValueError, match="size=4"):
        gru_forward(p, np.zeros((2, 3), np.float32), np.zeros((2, 5), np.float32))
