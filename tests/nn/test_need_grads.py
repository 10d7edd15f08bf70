"""Input-only backward (need_grads=False) gives the same input gradient and no parameter grads."""
import numpy as np

from tracker_lite.nn.gru import gru_backward, gru_forward, gru_init
from tracker_lite.nn.layers import mlp_backward, mlp_forward, mlp_init


def test_mlp_and_gru_input_only_backward_match_full_backward():
    rng = np.random.default_rng(0)
    p = mlp_init(rng, 5, 7, 2, 3)
    x = rng.normal(size=(4, 5)).astype(np.float32)
    y, c = mlp_forward(p, x)
    dy = rng.normal(size=y.shape).astype(np.float32)
    dx_full, g = mlp_backward(p, c, dy)
    dx_only, g_none = mlp_backward(p, c, dy, need_grads=False)
    np.testing.assert_array_equal(dx_full, dx_only)
    assert g is not None and g_none is None
    q = gru_init(rng, 3, 6)
    h, c = gru_forward(q, rng.normal(size=(4, 3)).astype(np.float32), rng.normal(size=(4, 6)).astype(np.float32))
    dh = rng.normal(size=h.shape).astype(np.float32)
    a = gru_backward(q, c, dh)
    b = gru_backward(q, c, dh, need_grads=False)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert b[2] is None


def test_actor_mean_matches_monte_carlo_mean_of_samples():
    from tracker_lite.nn.distributions import actor_dist_forward, actor_mean
    raw = np.array([[-3.0, 0.5, 2.0, -4.0, 3.0, 0.0]])          # mu near -1, mid, near +1
    u = np.random.default_rng(0).random((200000, 3))
    samples = actor_dist_forward(np.repeat(raw, len(u), 0), u)[0]
    np.testing.assert_allclose(actor_mean(raw)[0], samples.mean(0), atol=5e-3)
    assert actor_mean(raw)[0, 0] > np.tanh(raw[0, 0]) + 0.1       # pressed against -1: the mean moves inside the mode


def test_grad_sink_over_steps_equals_the_sum_of_per_step_grads():
    from tracker_lite.nn.layers import GradSink
    from tracker_lite.nn.tree import flatten, tree_add_, tree_astype, zeros_like
    rng = np.random.default_rng(2)
    p = tree_astype(mlp_init(rng, 5, 7, 2, 3), np.float64)
    q = tree_astype(gru_init(rng, 3, 6), np.float64)
    q["ln"]["g"] += rng.normal(size=18)
    idle = tree_astype(mlp_init(rng, 2, 2, 1, 2), np.float64)     # a layer no step touches: zero grads
    sink, summed = GradSink(), {"p": zeros_like(p), "q": zeros_like(q)}
    for _ in range(4):
        y, c = mlp_forward(p, rng.normal(size=(4, 5)))
        dy = rng.normal(size=y.shape)
        dx_sink, none = mlp_backward(p, c, dy, sink=sink)
        dx, g = mlp_backward(p, c, dy)
        np.testing.assert_array_equal(dx_sink, dx)
        assert none is None
        tree_add_(summed["p"], g)
        h, cg = gru_forward(q, rng.normal(size=(4, 3)), rng.normal(size=(4, 6)))
        dh = rng.normal(size=h.shape)
        a = gru_backward(q, cg, dh, sink=sink)
        b = gru_backward(q, cg, dh)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_allclose(a[1], b[1], rtol=1e-12)
        tree_add_(summed["q"], b[2])
    for name, tree in (("p", p), ("q", q)):
        got, want = flatten(sink.grads(tree)), flatten(summed[name])
        assert got.keys() == want.keys()
        for k in want:
            np.testing.assert_allclose(got[k], want[k], rtol=1e-12, atol=1e-12, err_msg=f"{name}/{k}")
    assert all(not v.any() for v in flatten(sink.grads(idle)).values())
