"""How much a feedforward on the target can give at best: the tuned PID plus a per-trajectory feedforward learnt by
iterative learning control (ILC) on the true plant, beside the PID alone, per type of target.

    OPENBLAS_NUM_THREADS=1 python benchmarks/headroom.py --preset finger --participants p1 p2 p3 pf \
        --gains-from runs/residual-finger
    OPENBLAS_NUM_THREADS=1 python benchmarks/headroom.py --preset manip --participants nominal

The residual controller (tracker+pid) adds to its PID's effort a learnt function of the target's motion. ILC is the
same kind of term with every advantage: a free command sequence for each trajectory (not a function of the target
window), learnt from `--iterations` repetitions of that very trajectory on the plant, from its true angle
(noise-free, not the sensor):

    u_ff[t] += gain x kp x mean(e[t + delay - 1 .. t + delay + 1]),    e = target - true angle   (deg -> kPa)

for every delay in `--delays`, keeping the one whose last repetition tracked best. Learnt with simulator seed
ILC_SEED, scored as benchmarks/residual.py scores (typed set and the preset's suite, seed EVAL_SEED: other sensor noise
and friction draws). So its ratio to the PID bounds from below what a residual of this kind could reach on this PID:
where ILC itself is near 1.0, no feedforward on the target gets far below the PID.

The PID: the shipped gains when tuned for the plant, else OUT/pid-<participant>/pid_gains.json of a
benchmarks/residual.py output folder (`--gains-from`), else tuned here (tune-pid's offline procedure).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from tracker_lite.config import make_config
from tracker_lite.control import build_pid
from tracker_lite.control.pid import split_forward
from tracker_lite.envs.tracking import TrackingEnv
from tracker_lite.hw.factory import make_env_for
from tracker_lite.run.driver import run_episode
from tracker_lite.run.evaluate import TYPED, evaluate_suite
from tracker_lite.task.suites import load_suite, suite_for
from tracker_lite.task.typed import TYPES, typed_trajectories

from residual import EVAL_SEED, publish, tuned_gains                    # this folder

ILC_SEED = 7


class ILC:
    """The PID's effort plus a stored feedforward for the trajectory it was told (begin_trajectory), then split."""

    def __init__(self, pid, ff: dict[str, np.ndarray]) -> None:
        self.pid, self.ff, self.u, self.t = pid, ff, None, 0

    def reset(self) -> None:
        self.pid.reset()
        self.t = 0

    def begin_trajectory(self, traj) -> None:
        self.u = self.ff.get(traj.name, np.zeros((traj.n_steps, self.pid.n)))      # (T, n) kPa
        self.t = 0

    def act(self, obs, tau_raw) -> np.ndarray:
        lo, hi = self.pid.effort_limits()
        u = np.clip(self.pid.effort(obs, tau_raw) + self.u[min(self.t, len(self.u) - 1)], lo, hi)
        self.t += 1
        return split_forward(self.pid.law, u[None])[0][0]


def true_mse(log) -> float:
    e = log.target_deg[1:] - log.true_angle_deg[1:]
    return float(np.mean(e * e))


def learn(cfg, gains_dir: Path, traj, iterations: int, gain: float, delay: int) -> tuple[np.ndarray, float]:
    """ILC's feedforward (T, n) kPa for one trajectory and delay, and the true-angle MSE of its last repetition."""
    env = make_env_for(cfg, seed=ILC_SEED)
    pid = build_pid(cfg, run_dir=gains_dir, env=env)
    T = traj.n_steps
    u = np.zeros((T, pid.n))                                                        # updated in place
    ctrl, k = ILC(pid, {traj.name: u}), gain * float(pid.gains.kp)
    mse = float("inf")
    for _ in range(iterations):
        log = run_episode(TrackingEnv(env, cfg.task), ctrl, traj, seed=ILC_SEED)
        mse = true_mse(log)
        e = log.target_deg - log.true_angle_deg                                       # (T, n), row 0 the start
        e = np.concatenate([e, np.repeat(e[-1:], delay + 2, axis=0)])
        smooth = (e[delay - 1:delay - 1 + T] + e[delay:delay + T] + e[delay + 1:delay + 1 + T]) / 3.0
        u += k * smooth
    return u, mse


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="finger")
    ap.add_argument("--participants", nargs="+", default=["p1"])
    ap.add_argument("--gains-from", type=Path, default=None, help="a benchmarks/residual.py --out folder")
    ap.add_argument("--iterations", type=int, default=20)
    ap.add_argument("--gain", type=float, default=0.3, help="ILC learning gain as a fraction of the PID's kp")
    ap.add_argument("--delays", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--out", type=Path, default=Path("runs/headroom"))
    a = ap.parse_args()
    if min(a.delays) < 1:
        sys.exit("--delays: each must be >= 1 (the command at t reaches the joint at t+1 at the earliest)")
    command = "OPENBLAS_NUM_THREADS=1 python " + " ".join(sys.argv)
    rows, record = [], {}
    for p in a.participants:
        cfg = make_config(a.preset, {"env.participant": p})
        shipped_or_tuned = tuned_gains(cfg, a.gains_from if a.gains_from is not None else a.out)
        gains_dir = shipped_or_tuned.parent
        env = make_env_for(cfg, seed=0)
        rng = getattr(env, "angle_range_deg", (cfg.task.angle_min_deg, cfg.task.angle_max_deg))
        lo, hi = (float(v) for v in rng)
        trajs = [t for ts in typed_trajectories(lo, hi).values() for t in ts] + load_suite(suite_for(cfg), (lo, hi), cfg.task.max_speed_dps)
        ff, chosen = {}, {}
        for tr in trajs:
            best = min((learn(cfg, gains_dir, tr, a.iterations, a.gain, d) + (d,) for d in a.delays),
                       key=lambda x: x[1])
            ff[tr.name], chosen[tr.name] = best[0], best[2]
            print(f"{p} {tr.name}: delay {best[2]}, last repetition {best[1]:.3g} deg^2 (true angle)", file=sys.stderr,
                  flush=True)
        make = lambda c, run_dir=None, env=None: ILC(build_pid(c, run_dir=gains_dir, env=env), ff)   # noqa: E731
        make.label = "pid+ilc"
        cell = {"delays": chosen}
        for suite in (TYPED, suite_for(cfg)):
            ilc = evaluate_suite(cfg, make, suite, seed=EVAL_SEED)
            pid = evaluate_suite(cfg, "pid", suite, seed=EVAL_SEED, controller_run_dir=gains_dir)
            cell[suite] = {"ilc": ilc["mean"], "pid": pid["mean"],
                           "types": {k: [ilc["types"][k], pid["types"][k]] for k in ilc.get("types", {})}}
        record[p] = cell
        t = cell[TYPED]["types"]
        s = cell[suite_for(cfg)]
        row = (f"| {p} | " + " | ".join(f"{t[k][0]:.3g} / {t[k][1]:.3g} (**{t[k][0] / t[k][1]:.2f}**)" for k in TYPES)
               + f" | {cell[TYPED]['ilc'] / cell[TYPED]['pid']:.2f} | {s['ilc'] / s['pid']:.2f} "
               f"({s['ilc']:.3g} / {s['pid']:.3g}) |")
        rows.append(row)
        print(row, flush=True)
    text = [f"# Headroom: the tuned PID plus ILC's feedforward against the PID alone ({a.preset}, MSE deg^2, "
            f"evaluation seed {EVAL_SEED}; learnt with seed {ILC_SEED}, {a.iterations} iterations, gain {a.gain:g} kp)",
            "", "| participant | " + " | ".join(f"{k}: ILC / PID (ratio)" for k in TYPES)
            + " | typed mean ratio | suite ratio |", "|---|" + "---|" * (len(TYPES) + 2), *rows, "",
            f"Command: `{command}`", ""]
    publish(a.out / "headroom", text, {"participants": record, "command": command})


if __name__ == "__main__":
    main()
