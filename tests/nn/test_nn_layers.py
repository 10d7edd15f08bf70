"""Dense, ELU, LayerNorm and MLP: float64 central-difference gradient checks over hypothesis shapes."""
import numpy as np
from hypothesis import given, settings, strategies as st

from tracker_lite.nn.gradcheck import check_grads
from tracker_lite.nn.layers import (dense_backward, dense_forward, dense_init, elu_backward, elu_forward,
                                    layernorm_backward, layernorm_forward, layernorm_init, mlp_backward,
                                    mlp_forward, mlp_init)
from tracker_lite.nn.tree import flatten, tree_astype
from hypothesis_profiles import examples

TOL = 1e-6
small = st.integers(1, 4)
lead_shapes = st.lists(st.integers(1, 3), min_size=0, max_size=2).map(tuple)
SETTINGS = settings(max_examples=examples(25), deadline=None)


def _check_layer(fwd, bwd, p, x, rng):
    """L = sum(w * f(p, x)); compare backward(dy = w) with central differences of L."""
    y, cache = fwd(p, x)
    w = rng.standard_normal(y.shape)
    dx, grads = bwd(p, cache, w)
    arrays = {"x": x, **{f"p/{k}": v for k, v in flatten(p).items()}}
    analytic = {"x": dx, **{f"p/{k}": v for k, v in flatten(grads).items()}}
    return check_grads(lambda: np.sum(w * fwd(p, x)[0]), arrays, analytic, tol=TOL)


@SETTINGS
@given(lead=lead_shapes, n_in=small, n_out=small, seed=st.integers(0, 2**16))
def test_dense_gradients(lead, n_in, n_out, seed):
    rng = np.random.default_rng(seed)
    p = tree_astype(dense_init(rng, n_in, n_out), np.float64)
    p["b"] += rng.standard_normal(n_out)
    x = rng.standard_normal(lead + (n_in,))
    _check_layer(dense_forward, dense_backward, p, x, rng)


@SETTINGS
@given(lead=lead_shapes, n=small, seed=st.integers(0, 2**16))
def test_elu_gradients(lead, n, seed):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal(lead + (n,)) * 2
    x[np.abs(x) < 1e-3] = 0.5                     # keep central differences off the kink at 0
    y, cache = elu_forward(x)
    w = rng.standard_normal(y.shape)
    check_grads(lambda: np.sum(w * elu_forward(x)[0]), {"x": x}, {"x": elu_backward(cache, w)}, tol=TOL)


def test_elu_values():
    x = np.array([-2.0, -0.5, 0.0, 0.5, 3.0])
    y, _ = elu_forward(x)
    np.testing.assert_allclose(y, np.where(x > 0, x, np.exp(x) - 1), rtol=1e-15)


@SETTINGS
@given(lead=lead_shapes, n=st.integers(3, 6), seed=st.integers(0, 2**16))
def test_layernorm_gradients(lead, n, seed):
    # n >= 3: at n = 2 the normalised output is +/- sqrt(var / (var + eps)) whatever x is, so the x-gradient
    # is only the eps term (~1e-4) and central differences' round-off (~3e-10) sits at the 1e-6 tolerance
    # (CI drew lead=(), n=2, seed=17617: rel error 1.39e-6 on a correct gradient)
    rng = np.random.default_rng(seed)
    p = tree_astype(layernorm_init(n), np.float64)
    p["g"] += 0.5 * rng.standard_normal(n)
    p["b"] += rng.standard_normal(n)
    x = rng.standard_normal(lead + (n,))
    _check_layer(layernorm_forward, layernorm_backward, p, x, rng)


def test_layernorm_normalises_with_keras_eps():
    rng = np.random.default_rng(0)
    x = rng.standard_normal((5, 8)) * 3 + 2
    y, _ = layernorm_forward(tree_astype(layernorm_init(8), np.float64), x)
    ref = (x - x.mean(-1, keepdims=True)) / np.sqrt(x.var(-1, keepdims=True) + 1e-3)
    np.testing.assert_allclose(y, ref, rtol=1e-12)


@SETTINGS
@given(lead=lead_shapes, n_in=small, hidden=small, layers=st.integers(0, 3), n_out=small,
       seed=st.integers(0, 2**16))
def test_mlp_gradients(lead, n_in, hidden, layers, n_out, seed):
    rng = np.random.default_rng(seed)
    p = tree_astype(mlp_init(rng, n_in, hidden, layers, n_out), np.float64)
    for k, v in flatten(p).items():
        if k.endswith("/b"):
            v += 0.3 * rng.standard_normal(v.shape)
    x = rng.standard_normal(lead + (n_in,))
    _check_layer(mlp_forward, mlp_backward, p, x, rng)


def test_mlp_structure_and_float32():
    rng = np.random.default_rng(0)
    p = mlp_init(rng, 5, 7, 2, 3)
    assert list(p) == ["l0", "l1", "out"]
    assert p["l0"]["w"].shape == (5, 7) and p["out"]["w"].shape == (7, 3)
    assert all(v.dtype == np.float32 for v in flatten(p).values())
    assert list(mlp_init(rng, 5, 7, 0, 3)) == ["out"]       # layers=0: one linear layer
    x = rng.standard_normal((2, 4, 5)).astype(np.float32)
    y, cache = mlp_forward(p, x)
    dx, g = mlp_backward(p, cache, np.ones_like(y))
    assert y.dtype == dx.dtype == np.float32 and y.shape == (2, 4, 3) and dx.shape == x.shape
    assert all(v.dtype == np.float32 for v in flatten(g).values())
    assert flatten(g).keys() == flatten(p).keys()


def test_dense_init_is_glorot_uniform_with_zero_bias():
    p = dense_init(np.random.default_rng(0), 200, 300)
    limit = np.sqrt(6 / 500)
    assert p["w"].dtype == np.float32 and np.all(np.abs(p["w"]) <= limit)
    assert abs(p["w"].std() - limit / np.sqrt(3)) < 0.02 * limit
    assert np.all(p["b"] == 0)


def test_dense_rejects_wrong_input_width():
    p = dense_init(np.random.default_rng(0), 3, 2)
    try:
        dense_forward(p, np.zeros((4, 5), np.float32))
    except ValueError as e:
        assert "5" in str(e) and "3" in str(e)
    else:
        raise AssertionError("a (4, 5) input to a 3-input layer must be refused")


def test_layernorm_gradient_at_width_2_is_right_to_round_off():
    """At width 2 the x-gradient is nearly zero: it still agrees with central differences to round-off."""
    rng = np.random.default_rng(17617)
    p = {"g": np.array([1.4951308, 0.70682717]), "b": np.array([0.51807771, 1.1411558])}
    x = np.array([-2.71946988, 0.34702561])
    y, cache = layernorm_forward(p, x)
    w = rng.standard_normal(y.shape)
    dx, _ = layernorm_backward(p, cache, w)
    errs = check_grads(lambda: np.sum(w * layernorm_forward(p, x)[0]), {"x": x}, {"x": dx}, tol=1e-4)
    assert errs["x"] < 1e-4 and np.linalg.norm(dx) < 1e-3      # tiny, and right to round-off
