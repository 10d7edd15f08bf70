"""Time forward+backward of the nn kernels (dense, GRU step, balanced KL, actor) at batch 16, float32, one thread.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_nn.py [--json] [--batch 16] [--widths 64,128,256]

Figures are the median (and the best) over repeats of the mean time per call, in microseconds;
on a shared machine the best repeat is the steadier estimate of the kernel's own cost. KL at
width w uses w // 16 groups of 16 classes, so widths 64 / 128 / 256 are 4x16 / 8x16 / 16x16 latents.
"""
from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")              # before numpy is imported: one BLAS thread

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from typing import Callable  # noqa: E402

import numpy as np  # noqa: E402

from tracker_lite.nn.distributions import (actor_dist_backward, actor_dist_forward, actor_entropy_backward,  # noqa: E402
                                           actor_entropy_forward, kl_balanced_backward, kl_balanced_forward)
from tracker_lite.nn.gru import gru_backward, gru_forward, gru_init  # noqa: E402
from tracker_lite.nn.layers import dense_backward, dense_forward, dense_init  # noqa: E402


def _time(fn: Callable[[], object], min_time: float = 0.05, repeats: int = 5) -> tuple[float, float]:
    """(median, best) over `repeats` of the mean seconds per call, each repeat lasting >= min_time."""
    fn()                                          # warm up
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < min_time / 4:
        fn()
        n += 1
    n = max(1, 4 * n)
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        out.append((time.perf_counter() - t0) / n)
    return float(np.median(out)), float(np.min(out))


def _dense(rng, w, batch):
    p = dense_init(rng, w, w)
    x = rng.standard_normal((batch, w)).astype(np.float32)
    dy = rng.standard_normal((batch, w)).astype(np.float32)

    def run():
        y, c = dense_forward(p, x)
        return dense_backward(p, c, dy)
    return run


def _gru(rng, w, batch):
    p = gru_init(rng, w, w)
    x = rng.standard_normal((batch, w)).astype(np.float32)
    h = rng.standard_normal((batch, w)).astype(np.float32)
    dh = rng.standard_normal((batch, w)).astype(np.float32)

    def run():
        y, c = gru_forward(p, x, h)
        return gru_backward(p, c, dh)
    return run


def _kl(rng, w, batch):
    G, K = max(1, w // 16), 16
    q = rng.standard_normal((batch, G, K)).astype(np.float32)
    p = rng.standard_normal((batch, G, K)).astype(np.float32)

    def run():
        loss, value, c = kl_balanced_forward(q, p, 0.8, 0.0)
        return kl_balanced_backward(c)
    return run


def _actor(rng, m, batch):
    raw = rng.standard_normal((batch, 2 * m)).astype(np.float32)
    u = rng.random((batch, m))
    da = np.ones((batch, m), np.float32)
    dent = np.ones(batch, np.float32)

    def run():
        a, c = actor_dist_forward(raw, u)
        e, ce = actor_entropy_forward(raw)
        return actor_dist_backward(c, da), actor_entropy_backward(ce, dent)
    return run


def bench_kernels(widths=(64, 128, 256), batch: int = 16, actor_dims: int = 2, verbose: bool = True,
                  min_time: float = 0.05) -> list[dict]:
    """Time forward+backward of dense (w->w), GRU step (in w, size w) and KL per width; print a table."""
    rng = np.random.default_rng(0)
    threads = os.environ.get("OPENBLAS_NUM_THREADS", "unset")
    rows = []
    for w in widths:
        for name, make in (("dense", _dense), ("gru_step", _gru), ("kl_balanced", _kl)):
            med, best = _time(make(rng, w, batch), min_time)
            rows.append({"kernel": name, "width": int(w), "batch": int(batch), "fwd_bwd_us": round(1e6 * med, 2),
                         "best_us": round(1e6 * best, 2), "dtype": "float32", "openblas_threads": threads})
    if actor_dims:
        med, best = _time(_actor(rng, actor_dims, batch), min_time)
        rows.append({"kernel": "actor_sample+entropy", "width": int(actor_dims), "batch": int(batch),
                     "fwd_bwd_us": round(1e6 * med, 2), "best_us": round(1e6 * best, 2), "dtype": "float32",
                     "openblas_threads": threads})
    if verbose:
        print(f"{'kernel':<22}{'width':>6}{'batch':>6}{'median us':>11}{'best us':>9}"
              f"   fwd+bwd per call (OPENBLAS_NUM_THREADS={threads})")
        for r in rows:
            print(f"{r['kernel']:<22}{r['width']:>6}{r['batch']:>6}{r['fwd_bwd_us']:>11.1f}{r['best_us']:>9.1f}")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print the rows as JSON instead of a table")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--widths", default="64,128,256")
    args = ap.parse_args()
    widths = tuple(int(w) for w in args.widths.split(","))
    rows = bench_kernels(widths, args.batch, verbose=not args.json)
    if args.json:
        print(json.dumps(rows, indent=2))


if __name__ == "__main__":
    main()
