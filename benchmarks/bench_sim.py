"""Simulator speed: median CPU time of one 100 ms control step and the x-real-time factor.

    python benchmarks/bench_sim.py [--steps 400]

Also prints the time-step convergence error (run at dt vs dt / 2, 3 s of random pressures).
"""
from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np

from tracker_lite.envs.params import RAD, preset_params
from tracker_lite.bench import bench_step
from tracker_lite.envs.sim import MuscleSim


def convergence_deg(preset: str, seeds: int = 5) -> float:
    """Max |theta(dt) - theta(dt / 2)| (deg) over 3 s runs of random held pressures."""
    P = preset_params(preset)
    worst = 0.0
    for seed in range(seeds):
        acts = np.random.default_rng(seed).uniform(0.0, 500e3, size=(30, 2))
        runs = []
        for dt in (P.dt, P.dt / 2):
            sim = MuscleSim(replace(P, dt=dt))
            runs.append([sim.advance(tuple(a), 0.1) / RAD for a in acts])
        worst = max(worst, float(np.max(np.abs(np.subtract(*runs)))))
    return worst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400, help="control steps timed per preset")
    ap.add_argument("--json", action="store_true", help="print one JSON line per preset")
    args = ap.parse_args()
    for preset in ("manip", "finger"):
        r = bench_step(preset, args.steps)
        r["convergence_deg"] = convergence_deg(preset)
        if args.json:
            print(json.dumps(r))
        else:
            print(f"{preset:7s} dt {r['dt_ms']:.1f} ms: {r['step_ms_median']:.3f} ms CPU per 100 ms step "
                  f"({r['x_realtime']:.0f}x real time); |theta(dt) - theta(dt/2)| <= {r['convergence_deg']:.4f} deg")


if __name__ == "__main__":
    main()
