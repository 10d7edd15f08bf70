"""Adam (hand-computed steps, global-norm clipping, weight decay), parameter trees, save/load."""

import numpy as np
import pytest

from tracker_lite.files import DamagedFileError
from tracker_lite.nn.adam import adam_init, adam_update, global_norm
from tracker_lite.nn.io import load_params, save_params
from tracker_lite.nn.layers import mlp_init
from tracker_lite.nn.tree import flatten, tree_add_, tree_map, unflatten, zeros_like


def _tree(rng, dtype=np.float64):
    return {"a": {"w": rng.standard_normal((3, 2)).astype(dtype), "b": rng.standard_normal(2).astype(dtype)},
            "c": rng.standard_normal(4).astype(dtype)}


# ------------------------------------------------------------------ trees

def test_flatten_unflatten_round_trip_and_helpers():
    rng = np.random.default_rng(0)
    t = {"enc": mlp_init(rng, 2, 3, 1, 1), "x": np.ones(2)}
    flat = flatten(t)
    assert list(flat) == ["enc/l0/w", "enc/l0/b", "enc/out/w", "enc/out/b", "x"]
    back = unflatten(flat)
    assert flatten(back).keys() == flat.keys() and back["enc"]["l0"]["w"] is flat["enc/l0/w"]
    z = zeros_like(t)
    tree_add_(z, t)
    tree_add_(z, t)
    for k, v in flatten(z).items():
        np.testing.assert_array_equal(v, 2 * flat[k])
    s = tree_map(lambda a, b: a - b, z, t)
    np.testing.assert_array_equal(flatten(s)["x"], flat["x"])
    with pytest.raises(ValueError):
        flatten({"a/b": np.ones(1)})
    with pytest.raises(ValueError):
        tree_add_(z, {"enc": t["enc"]})


# ------------------------------------------------------------------ Adam

def test_adam_first_two_steps_match_hand_computation():
    rng = np.random.default_rng(1)
    p = _tree(rng)
    p0 = flatten(p)
    p0 = {k: v.copy() for k, v in p0.items()}
    g1, g2 = _tree(rng), _tree(rng)
    state = adam_init(p)
    lr, eps, b1, b2 = 1e-2, 1e-5, 0.9, 0.999
    adam_update(p, g1, state, lr, eps=eps, clip=None)
    adam_update(p, g2, state, lr, eps=eps, clip=None)
    assert state["t"] == 2
    for k in p0:
        a, b = flatten(g1)[k], flatten(g2)[k]
        x1 = p0[k] - lr * a / (np.abs(a) + eps)   # step 1: m_hat = g, v_hat = g^2
        m = b1 * (1 - b1) * a + (1 - b1) * b
        v = b2 * (1 - b2) * a * a + (1 - b2) * b * b
        x2 = x1 - lr * (m / (1 - b1 ** 2)) / (np.sqrt(v / (1 - b2 ** 2)) + eps)
        np.testing.assert_allclose(flatten(p)[k], x2, rtol=1e-12, atol=1e-15, err_msg=k)
        np.testing.assert_allclose(flatten(state["m"])[k], m, rtol=1e-12)


def test_global_norm_clipping_keeps_direction():
    rng = np.random.default_rng(2)
    p, g = _tree(rng), tree_map(lambda a: 100.0 * a, _tree(rng))
    norm = global_norm(g)
    assert norm > 100
    state = adam_init(p)
    out = adam_update(p, g, state, 1e-3, clip=10.0)
    assert out["grad_norm"] == pytest.approx(norm) and out["clip_scale"] == pytest.approx(10.0 / norm)
    clipped = tree_map(lambda m: m / 0.1, state["m"])        # after one step m = (1 - b1) * clipped grad
    assert global_norm(clipped) == pytest.approx(10.0, rel=1e-12)
    a = np.concatenate([v.ravel() for v in flatten(clipped).values()])
    b = np.concatenate([v.ravel() for v in flatten(g).values()])
    assert a @ b / (np.linalg.norm(a) * np.linalg.norm(b)) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(a, b * 10.0 / norm, rtol=1e-12)


def test_no_clip_below_threshold_and_weight_decay_is_decoupled():
    rng = np.random.default_rng(3)
    p = _tree(rng)
    before = {k: v.copy() for k, v in flatten(p).items()}
    out = adam_update(p, zeros_like(p), adam_init(p), lr=1.0, weight_decay=0.01)
    assert out["clip_scale"] == 1.0 and out["grad_norm"] == 0.0
    for k, v in flatten(p).items():                # zero grads: only the decay acts, independent of lr
        np.testing.assert_allclose(v, 0.99 * before[k], rtol=1e-15)


def test_adam_refuses_mismatched_or_nonfinite_grads():
    rng = np.random.default_rng(4)
    p = _tree(rng)
    state = adam_init(p)
    with pytest.raises(KeyError, match="missing"):
        adam_update(p, {"a": p["a"]}, state, 1e-3)
    g = _tree(rng)
    g["c"][0] = np.nan
    before = flatten(p)["c"].copy()
    with pytest.raises(FloatingPointError, match="c"):
        adam_update(p, g, state, 1e-3)
    np.testing.assert_array_equal(flatten(p)["c"], before)
    assert state["t"] == 0


def test_adam_float32_stays_float32():
    rng = np.random.default_rng(5)
    p, g = _tree(rng, np.float32), _tree(rng, np.float32)
    state = adam_init(p)
    adam_update(p, g, state, 1e-3)
    assert all(v.dtype == np.float32 for v in flatten(p).values())
    assert all(v.dtype == np.float32 for v in flatten(state["v"]).values())


# ------------------------------------------------------------------ save / load

@pytest.fixture
def saved(tmp_path):
    rng = np.random.default_rng(6)
    p = mlp_init(rng, 3, 5, 2, 2)
    state = adam_init(p)
    adam_update(p, tree_map(lambda a: np.ones_like(a), p), state, 1e-3)
    path = tmp_path / "ckpt.npz"
    save_params(path, p, state, extra={"step": np.array(7), "ret_scale": np.array([1.5, 2.0])})
    return path, p, state


def test_save_load_is_bit_identical(saved):
    path, p, state = saved
    q, s, extra = load_params(path, like=p)
    for k, v in flatten(p).items():
        got = flatten(q)[k]
        assert got.dtype == v.dtype and got.tobytes() == v.tobytes(), k
        assert flatten(s["m"])[k].tobytes() == flatten(state["m"])[k].tobytes()
        assert flatten(s["v"])[k].tobytes() == flatten(state["v"])[k].tobytes()
    assert s["t"] == state["t"] == 1
    assert int(extra["step"]) == 7 and extra["ret_scale"].tolist() == [1.5, 2.0]
    q2, s2, _ = load_params(path)
    adam_update(q2, tree_map(np.ones_like, q2), s2, 1e-3)   # loaded arrays are writable
    save_params(path, q, None)
    assert load_params(path)[1] is None


def test_wrong_shape_missing_and_unexpected_keys_are_refused(saved, tmp_path):
    path, p, _ = saved
    bad = mlp_init(np.random.default_rng(0), 3, 6, 2, 2)
    with pytest.raises(DamagedFileError) as e:
        load_params(path, like=bad)
    assert str(path) in str(e.value) and "params/l0/w" in str(e.value) and "(3, 5)" in str(e.value)
    with pytest.raises(DamagedFileError, match="missing key 'params/extra/w'"):
        load_params(path, like={**p, "extra": {"w": np.zeros(1, np.float32)}})
    with pytest.raises(DamagedFileError, match="unexpected key 'params/out/"):
        load_params(path, like={k: v for k, v in p.items() if k != "out"})


def test_pickled_file_is_refused_naming_file_and_key(tmp_path):
    path = tmp_path / "evil.npz"
    np.savez(path, **{"params/w": np.zeros(2, np.float32), "params/obj": np.array([{"x": 1}], dtype=object)})
    with pytest.raises(DamagedFileError) as e:
        load_params(path)
    assert str(path) in str(e.value) and "params/obj" in str(e.value) and "pickle" in str(e.value)


@pytest.mark.parametrize("frac", [0.3, 0.6, 0.97])
def test_truncated_file_is_refused_naming_file_and_key(saved, frac):
    path, p, _ = saved
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * frac)])
    with pytest.raises(DamagedFileError) as e:
        load_params(path, like=p)
    msg = str(e.value)
    assert str(path) in msg and "truncated" in msg and "key '" in msg


def test_nan_in_file_is_refused(tmp_path):
    path = tmp_path / "nan.npz"
    save_params(path, {"w": np.array([1.0, np.nan], np.float32)})
    with pytest.raises(DamagedFileError, match="'params/w'"):
        load_params(path)
