"""The checker itself can fail: deliberately wrong backward passes must be caught."""
import numpy as np
import pytest

from tracker_lite.nn import gru as gru_mod
from tracker_lite.nn import layers as layers_mod
from tracker_lite.nn.gradcheck import check_grads, numerical_grad, rel_error
from tracker_lite.nn.gru import gru_backward, gru_forward, gru_init
from tracker_lite.nn.layers import layernorm_backward, mlp_backward, mlp_forward, mlp_init
from tracker_lite.nn.tree import flatten, tree_astype


def _gru_check(rng):
    p = tree_astype(gru_init(rng, 3, 4), np.float64)
    p["ln"]["b"] += 0.3 * rng.standard_normal(12)
    x, h = rng.standard_normal((2, 3)), rng.standard_normal((2, 4))
    y, cache = gru_forward(p, x, h)
    w = rng.standard_normal(y.shape)
    dx, dh, g = gru_backward(p, cache, w)
    arrays = {"x": x, "h": h, **{k: v for k, v in flatten(p).items()}}
    analytic = {"x": dx, "h": dh, **{k: v for k, v in flatten(g).items()}}
    return check_grads(lambda: np.sum(w * gru_forward(p, x, h)[0]), arrays, analytic)


def _pre_activation_tanh_bug(p, cache, dh_new, need_grads=True, sink=None):
    """The classic ported-GRU bug: tanh' evaluated with the pre-activation a instead of c = tanh(a)."""
    cl, ru, pc, c, h = cache
    r, u = ru[:, 0], ru[:, 1]
    dc = u * dh_new
    du = (c - h) * dh_new * u * (1 - u)
    a = r * pc
    da = dc * (1 - a * a)                         # wrong: should be 1 - c^2
    dpre = np.concatenate([da * pc * r * (1 - r), da * r, du], axis=1)
    dq, gln = layernorm_backward(p["ln"], cl, dpre)
    return dq, dh_new - dc, gln


def test_correct_gru_passes_and_wrong_tanh_derivative_is_caught(monkeypatch):
    errs = _gru_check(np.random.default_rng(0))
    assert max(errs.values()) < 1e-6
    monkeypatch.setattr(gru_mod, "_cell_backward", _pre_activation_tanh_bug)
    with pytest.raises(AssertionError, match="gradient check failed"):
        _gru_check(np.random.default_rng(0))


def test_wrong_elu_derivative_is_caught(monkeypatch):
    rng = np.random.default_rng(1)
    p = tree_astype(mlp_init(rng, 3, 4, 2, 2), np.float64)
    x = rng.standard_normal((5, 3)) * 2
    monkeypatch.setattr(layers_mod, "elu_backward", lambda cache, dy: dy * (cache > 0))   # forgets exp(x) side
    y, cache = mlp_forward(p, x)
    w = rng.standard_normal(y.shape)
    dx, g = mlp_backward(p, cache, w)
    with pytest.raises(AssertionError, match="x: rel error"):
        check_grads(lambda: np.sum(w * mlp_forward(p, x)[0]), {"x": x, **flatten(p)}, {"x": dx, **flatten(g)})


def test_small_relative_error_is_caught_and_helpers_behave():
    x = np.array([0.3, -1.2, 2.0])
    f = lambda: float(np.sum(np.sin(x)))
    num = numerical_grad(f, x)
    np.testing.assert_array_equal(x, [0.3, -1.2, 2.0])        # restored after perturbation
    assert rel_error(num, np.cos(x)) < 1e-9
    check_grads(f, {"x": x}, {"x": np.cos(x)})
    with pytest.raises(AssertionError):
        check_grads(f, {"x": x}, {"x": np.cos(x) * (1 + 1e-4)})   # a 1e-4 slip is not within 1e-6
    with pytest.raises(TypeError):
        numerical_grad(f, x.astype(np.float32))
    assert rel_error(np.zeros(3), np.zeros(3)) == 0.0
