"""The float32 hot path agrees with float64, and the kernel bench returns well-formed rows."""
import sys
from pathlib import Path

import numpy as np

from tracker_lite.nn import distributions as D
from tracker_lite.nn.gru import gru_backward, gru_forward, gru_init
from tracker_lite.nn.layers import mlp_backward, mlp_forward, mlp_init
from tracker_lite.nn.tree import flatten, tree_astype


def assert_close(a32, a64, tol=2e-4):
    assert a32.dtype == np.float32
    assert np.linalg.norm(a32 - a64) <= tol * max(np.linalg.norm(a64), 1e-6)


def test_float32_paths_match_float64():
    rng = np.random.default_rng(0)
    p32 = mlp_init(rng, 6, 32, 2, 4)
    p64 = tree_astype(p32, np.float64)
    x64 = rng.standard_normal((4, 5, 6))
    y32, c32 = mlp_forward(p32, x64.astype(np.float32))
    y64, c64 = mlp_forward(p64, x64)
    assert_close(y32, y64)
    dy = rng.standard_normal(y64.shape)
    dx32, g32 = mlp_backward(p32, c32, dy.astype(np.float32))
    dx64, g64 = mlp_backward(p64, c64, dy)
    assert_close(dx32, dx64)
    for k, v in flatten(g32).items():
        assert_close(v, flatten(g64)[k])
    q32 = gru_init(rng, 6, 16)
    q64 = tree_astype(q32, np.float64)
    h0 = rng.standard_normal((4, 16))
    xg = x64[:, 0]                                 # (4, 6)
    h32, k32 = gru_forward(q32, xg.astype(np.float32), h0.astype(np.float32))
    h64, k64 = gru_forward(q64, xg, h0)
    assert_close(h32, h64)
    dh = rng.standard_normal(h64.shape)
    r32 = gru_backward(q32, k32, dh.astype(np.float32))
    r64 = gru_backward(q64, k64, dh)
    assert_close(r32[0], r64[0])
    assert_close(r32[1], r64[1])
    for k, v in flatten(r32[2]).items():
        assert_close(v, flatten(r64[2])[k])
    raw = rng.standard_normal((8, 4))
    u = rng.random((8, 2))
    a32, _ = D.actor_dist_forward(raw.astype(np.float32), u)
    a64, _ = D.actor_dist_forward(raw, u)
    assert_close(a32, a64, 1e-6)


def test_bench_kernels_rows():
    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
    from bench_nn import bench_kernels
    rows = bench_kernels(widths=(16,), batch=4, verbose=False, min_time=0.002)
    assert [r["kernel"] for r in rows] == ["dense", "gru_step", "kl_balanced", "actor_sample+entropy"]
    assert all(r["fwd_bwd_us"] > 0 and r["batch"] == 4 and r["dtype"] == "float32" for r in rows)
