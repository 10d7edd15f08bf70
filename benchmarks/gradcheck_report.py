"""Print the largest float64 gradient-check error of every backward pass over a few random cases.

    python benchmarks/gradcheck_report.py [--cases 10]

The tests (tests/nn) assert the same checks over hypothesis-drawn shapes; this prints the figures.
"""
from __future__ import annotations

import argparse

import numpy as np

from tracker_lite.nn import distributions as D
from tracker_lite.nn.gradcheck import check_grads
from tracker_lite.nn.gru import gru_backward, gru_forward, gru_init
from tracker_lite.nn.layers import (dense_backward, dense_forward, dense_init, elu_backward, elu_forward,
                                    layernorm_backward, layernorm_forward, layernorm_init, mlp_backward, mlp_forward,
                                    mlp_init)
from tracker_lite.nn.tree import flatten, tree_astype


def _perturbed(p, rng):
    for v in flatten(p).values():
        v += 0.3 * rng.standard_normal(v.shape)
    return p


def _layer(fwd, bwd, p, x, rng):
    y, c = fwd(p, x)
    w = rng.standard_normal(y.shape)
    dx, g = bwd(p, c, w)
    return check_grads(lambda: np.sum(w * fwd(p, x)[0]), {"x": x, **flatten(p)}, {"x": dx, **flatten(g)}, tol=np.inf)


def _cases(rng):
    B, n, m, S, T, G, K = 3, 4, 5, 4, 4, 3, 4
    yield "dense", lambda: _layer(dense_forward, dense_backward, _perturbed(tree_astype(dense_init(rng, n, m), np.float64), rng),
                                  rng.standard_normal((B, 2, n)), rng)
    x = rng.standard_normal((B, n)) * 2
    w = rng.standard_normal(x.shape)
    yield "elu", lambda: check_grads(lambda: np.sum(w * elu_forward(x)[0]), {"x": x}, {"x": elu_backward(elu_forward(x)[1], w)}, tol=np.inf)
    yield "layernorm", lambda: _layer(layernorm_forward, layernorm_backward,
                                      _perturbed(tree_astype(layernorm_init(m), np.float64), rng), rng.standard_normal((B, m)), rng)
    yield "mlp", lambda: _layer(mlp_forward, mlp_backward, _perturbed(tree_astype(mlp_init(rng, n, 6, 2, m), np.float64), rng),
                                rng.standard_normal((B, n)), rng)
    p = _perturbed(tree_astype(gru_init(rng, n, S), np.float64), rng)
    x, h = rng.standard_normal((B, n)), rng.standard_normal((B, S))
    wh = rng.standard_normal((B, S))

    def gru_step():
        dx, dh, g = gru_backward(p, gru_forward(p, x, h)[1], wh)
        return check_grads(lambda: np.sum(wh * gru_forward(p, x, h)[0]), {"x": x, "h": h, **flatten(p)},
                           {"x": dx, "h": dh, **flatten(g)}, tol=np.inf)
    yield "gru_step", gru_step
    logits, u = 2 * rng.standard_normal((B, G, K)), rng.random((B, G))
    wz = rng.standard_normal((B, G, K))
    for mix in (0.0, 0.01):
        yield f"onehot_st(unimix={mix})", lambda mix=mix: check_grads(
            lambda: np.sum(wz * D.onehot_sample_forward(logits, u, mix)[1]), {"logits": logits},
            {"logits": D.onehot_sample_backward(D.onehot_sample_forward(logits, u, mix)[2], wz)}, tol=np.inf)
    q, pr = 2 * rng.standard_normal((B, G, K)), 2 * rng.standard_normal((B, G, K))
    v = float(D.categorical_kl_forward(q, pr)[0].mean())
    for name, free in (("kl_balanced(free off)", 0.0), ("kl_balanced(free on, active)", 0.5 * v)):
        def kl(free=free):
            dq, dp = D.kl_balanced_backward(D.kl_balanced_forward(q, pr, 0.8, free)[2])
            f = lambda: D.kl_balanced_forward(q, pr, 0.8, free)[0]
            return {**check_grads(f, {"post": q}, {"post": dq / 0.2}, tol=np.inf),
                    **check_grads(f, {"prior": pr}, {"prior": dp / 0.8}, tol=np.inf)}
        yield name, kl
    raw = rng.standard_normal((B, 2 * 2)) * 2
    un = rng.uniform(0.01, 0.99, (B, 2))
    wa, wl = rng.standard_normal((B, 2)), rng.standard_normal(B)
    yield "actor_sample", lambda: check_grads(lambda: np.sum(wa * D.actor_dist_forward(raw, un)[0]), {"raw": raw},
                                              {"raw": D.actor_dist_backward(D.actor_dist_forward(raw, un)[1], wa)}, tol=np.inf)
    yield "actor_entropy", lambda: check_grads(lambda: np.sum(wl * D.actor_entropy_forward(raw)[0]), {"raw": raw},
                                               {"raw": D.actor_entropy_backward(D.actor_entropy_forward(raw)[1], wl)}, tol=np.inf)
    pred, tgt = rng.standard_normal((B, T, m)), rng.standard_normal((B, T, m))
    yield "gauss_nll", lambda: check_grads(lambda: D.gauss_nll_forward(pred, tgt)[0], {"pred": pred},
                                           {"pred": D.gauss_nll_backward(D.gauss_nll_forward(pred, tgt)[1])}, tol=np.inf)


def gradcheck_report(cases: int = 10, seed: int = 0) -> dict[str, float]:
    """{kernel: max relative error over `cases` random draws and all its inputs/parameters}."""
    worst: dict[str, float] = {}
    for i in range(cases):
        for name, run in _cases(np.random.default_rng(seed + i)):
            worst[name] = max(worst.get(name, 0.0), max(run().values()))
    return worst


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=10)
    args = ap.parse_args()
    for k, e in gradcheck_report(args.cases).items():
        print(f"{k:<30} max rel error {e:.2e}")
