"""Benchmark: the world model's open-loop angle prediction against hold-last and linear ARX.

    OPENBLAS_NUM_THREADS=1 python benchmarks/bench_world_model.py [--steps 10000] [--updates 2000] [--seed 0]

Collects exploratory data (random pressures and noisy PID) on the nominal manipulator
simulator, trains only the world model for a number of updates on it, then reports open-loop
RMSE at 1, 10 and 50 steps on held-out episodes, and the median world-model update time.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tracker_lite.config import make_config, parse_set
from tracker_lite.model.agent import Agent
from tracker_lite.run.wm_check import format_report, world_model_report, write_svg
from tracker_lite.run.collect import collect_episodes
from tracker_lite.run.replay import Replay


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="default")
    ap.add_argument("--steps", type=int, default=10000)
    ap.add_argument("--updates", type=int, default=2000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", dest="sets", action="append", default=[])
    ap.add_argument("--out", default=None, help="directory for report.json and the SVG")
    a = ap.parse_args()
    cfg = make_config(a.preset, parse_set(a.sets))
    t0 = time.time()
    train_eps = collect_episodes(cfg, a.steps, a.seed)
    test_eps = collect_episodes(cfg, 2000, a.seed + 1)
    print(f"collected {sum(len(e['obs']) for e in train_eps)} training and {sum(len(e['obs']) for e in test_eps)} "
          f"held-out steps in {time.time() - t0:.0f} s", file=sys.stderr)
    out = Path(a.out or tempfile.mkdtemp(prefix="bench-wm-"))
    replay = Replay(out / "episodes", seed=a.seed)
    for ep in train_eps:
        replay.add(ep)
    agent = Agent(cfg, seed=a.seed)
    times = []
    for u in range(a.updates):
        t = time.perf_counter()
        m, _ = agent.train_world_model(replay.sample(cfg.train.batch, cfg.train.seq_len))
        times.append(time.perf_counter() - t)
        if (u + 1) % max(1, a.updates // 10) == 0:
            print(f"update {u + 1}/{a.updates}  loss {m['wm/loss']:.4f}  dec {m['wm/dec']:.5f}  kl {m['wm/kl']:.3f}  "
                  f"rew {m['wm/rew']:.6f}", file=sys.stderr)
    rep = world_model_report(agent, train_eps, test_eps)
    rep["update_s_median"] = float(np.median(times))
    rep["command"] = " ".join(sys.argv)
    print(format_report(rep))
    print(f"world-model update (preset {a.preset}, B={cfg.train.batch}, T={cfg.train.seq_len}): "
          f"median {1000 * rep['update_s_median']:.0f} ms")
    (out / "report.json").write_text(json.dumps(rep, indent=1))
    write_svg(rep, out / "open_loop.svg")
    print(f"wrote {out / 'report.json'} and {out / 'open_loop.svg'}")


if __name__ == "__main__":
    main()
