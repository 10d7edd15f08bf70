"""The angle-sensor check (envs/plausibility.py) on the simulator: false alarms in normal use, and how soon it
catches a frozen reading.

False alarms: for each participant, `--steps` steps of training-like acting (the prefill's random pressures and
noisy PID, then an untrained policy acting with exploration noise) and `--steps` of playing (the tuned PID and the
untrained policy's mean action on the finger suite), all through SafetyWrapper; every sensor_* safe state is
counted (and acknowledged, so the count goes on). Twice: with the simulator's own response (no user) and with the
response fitted from a calibration profile of that participant (a user).

Detection: the finger suite played by the tuned PID; at step 30 of each trajectory the angle reading freezes (exact,
or with 0.05 deg of noise); the device time from the first frozen reading to the safe state.

    OPENBLAS_NUM_THREADS=1 python benchmarks/sensor_check.py --steps 12000
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from tracker_lite.config import make_config, with_overrides                 # noqa: E402
from tracker_lite.envs import make_env                                      # noqa: E402
from tracker_lite.envs.safety import SafetyWrapper                          # noqa: E402
from tracker_lite.envs.tracking import TrackingEnv                         # noqa: E402
from tracker_lite.model.agent import Agent                                 # noqa: E402
from tracker_lite.run.controllers import build_controller                  # noqa: E402
from tracker_lite.run.driver import draw_episode, prefill_behaviour, run_episode, training_trajectories  # noqa: E402
from tracker_lite.run.policy import PolicyController                       # noqa: E402
from tracker_lite.task.suites import load_suite                            # noqa: E402

PARTICIPANTS = ("p1", "p2", "p3", "pf")


def _wrapped(cfg, seed: int, response=None):
    env = make_env(cfg.env, seed)
    if response is not None:
        env.response = response
    return env, SafetyWrapper(env, log=lambda m: None)


def _profile_response(participant: str):
    """A calibration of `participant` on the simulator, through the CLI's own procedure; its fitted response."""
    from click.testing import CliRunner
    from tracker_lite.cli import main
    from tracker_lite.users.profile import load_profile
    from tracker_lite.users.ranges import profile_response
    with tempfile.TemporaryDirectory() as d:
        env = {"TRACKER_LITE_CALIBRATION_DIR": d, "TRACKER_LITE_RUNS": d}
        res = CliRunner().invoke(main, ["calibrate", "--user", "bench", "--participant", participant, "--yes"], env=env)
        assert res.exit_code == 0, res.output
        os.environ["TRACKER_LITE_CALIBRATION_DIR"] = d
        try:
            prof = load_profile("bench")
        finally:
            del os.environ["TRACKER_LITE_CALIBRATION_DIR"]
    return profile_response(prof), float(prof.zero_offset_deg)


def false_alarms(cfg, steps: int, seed: int, response=None) -> dict:
    """sensor_* safe states over `steps` steps of each use; the other safe states counted beside them."""
    env, safe = _wrapped(cfg, seed, response)
    tracking = TrackingEnv(safe, cfg.task)
    rng = np.random.default_rng(seed)
    trajs = training_trajectories(cfg, seed)
    agent = Agent(cfg, trajs, 1, 2, seed=seed)
    explore = PolicyController(agent, cfg.env.p_limit_kpa, explore=True)
    mean = PolicyController(agent, cfg.env.p_limit_kpa)
    pid = build_controller("pid", cfg, env=env)
    suite = load_suite("finger", env.angle_range_deg, cfg.task.max_speed_dps)
    out = {"training": {"steps": 0, "sensor": 0, "other": 0}, "playing": {"steps": 0, "sensor": 0, "other": 0}}
    jumps = []
    for use in ("training", "playing"):
        ep = 0
        while out[use]["steps"] < steps:
            if use == "training":
                traj, s = draw_episode(trajs, rng)
                behaviour = prefill_behaviour(cfg, safe, ep, rng) if ep % 3 < 2 else explore
            else:
                traj, s = suite[ep % len(suite)], seed + ep
                behaviour = pid if ep % 2 == 0 else mean
            log = run_episode(tracking, behaviour, traj, s)
            out[use]["steps"] += log.steps_completed
            a = np.asarray(log.angle_deg, float).reshape(-1)[:log.steps_completed + 1]
            if a.size > 1 and np.all(np.isfinite(a)):
                jumps.append(float(np.abs(np.diff(a)).max()))
            if log.stopped_by is not None:
                kind = "sensor" if log.stopped_by.startswith("sensor_") else "other"
                out[use][kind] += 1
                out[use].setdefault("reasons", []).append(log.stopped_by)
                safe.acknowledge()
            ep += 1
    out["largest_step_deg"] = max(jumps) if jumps else None
    return out


class Freezer:
    """Wraps a simulator: from step `at` on, the angle reading stays at its value then (plus `noise` deg)."""

    def __init__(self, env, at: int, noise: float, seed: int):
        self.env, self.at, self.noise, self.k, self.held = env, at, noise, 0, None
        self.rng = np.random.default_rng(seed)
        self.cmds: list = []

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self, seed=None, options=None):
        self.k, self.held, self.cmds = 0, None, []
        return self.env.reset(seed=seed, options=options)

    def step(self, a):
        obs, r, term, trunc, info = self.env.step(a)
        self.k += 1
        self.cmds.append(np.array(a, float))
        if self.k >= self.at:
            if self.held is None:
                self.held = float(obs[0])
            obs = obs.copy()
            obs[0] = self.held + self.noise * self.rng.standard_normal()
        return obs, r, term, trunc, info


APART_DEG = 2.0      # the frozen reading has stopped following the joint once the true angle is this far from it


def detection(cfg, noise: float, seed: int, response=None, at: int = 30) -> list[tuple]:
    """Per finger-suite trajectory: device seconds (from the first frozen reading, from the first step at which the
    simulator's true angle is APART_DEG from the frozen reading) to the safe state; (None, None): not caught."""
    base = make_env(cfg.env, seed)
    if response is not None:
        base.response = response
    frozen = Freezer(base, at, noise, seed)
    safe = SafetyWrapper(frozen, log=lambda m: None)
    tracking = TrackingEnv(safe, cfg.task)
    pid = build_controller("pid", cfg, env=base)
    out = []
    for i, traj in enumerate(load_suite("finger", base.angle_range_deg, cfg.task.max_speed_dps)):
        log = run_episode(tracking, pid, traj, seed + i)
        if log.stopped_by != "sensor_frozen":
            out.append((None, None))
        else:
            trip = log.steps_completed + 1                     # the step whose reading tripped it
            true = np.asarray(log.true_angle_deg, float).reshape(-1)
            held = float(np.asarray(log.angle_deg, float).reshape(-1)[at])
            apart = next((k for k in range(at, trip + 1) if k < true.size and abs(true[k] - held) > APART_DEG), trip)
            period = cfg.env.control_period_s
            out.append((round((trip - at) * period, 2), round((trip - apart) * period, 2)))
        safe.acknowledge()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=12000, help="steps of each use (training, playing) per participant")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--participants", nargs="+", default=list(PARTICIPANTS))
    a = ap.parse_args()
    t0 = time.time()
    rows = {}
    for part in a.participants:
        cfg = make_config("finger", {"env.participant": part})
        fitted, offset = _profile_response(part)
        # the profile's response is in the user's frame: the raw simulator reads `offset` more
        raw = None if fitted is None else dataclasses.replace(fitted, rest_deg=fitted.rest_deg + offset,
                                                              lo_deg=-np.inf, hi_deg=np.inf)
        rows[part] = {
            "simulator_response": false_alarms(cfg, a.steps, a.seed),
            "profile_response": false_alarms(cfg, a.steps, a.seed, raw),
            "profile": None if fitted is None else vars(fitted),
            "detect_s_exact": detection(cfg, 0.0, a.seed, raw),
            "detect_s_noise_0.05": detection(cfg, 0.05, a.seed, raw),
        }
        print(part, json.dumps(rows[part]), flush=True)
    total = sum(r[k][u]["sensor"] for r in rows.values() for k in ("simulator_response", "profile_response")
                for u in ("training", "playing"))
    steps = sum(r[k][u]["steps"] for r in rows.values() for k in ("simulator_response", "profile_response")
                for u in ("training", "playing"))
    det = [x for r in rows.values() for k in ("detect_s_exact", "detect_s_noise_0.05") for x in r[k]]
    caught = [x[1] for x in det if x[0] is not None]
    from_freeze = [x[0] for x in det if x[0] is not None]
    print(f"sensor false alarms: {total} over {steps} steps ({len(rows)} participants x 2 responses x 2 uses); "
          f"frozen readings caught {len(caught)} of {len(det)}; device time to the safe state from the step the true "
          f"angle left the frozen reading by {APART_DEG:g} deg: max {max(caught, default=float('nan')):.1f} s, median "
          f"{np.median(caught) if caught else float('nan'):.1f} s; from the freeze: max "
          f"{max(from_freeze, default=float('nan')):.1f} s, median "
          f"{np.median(from_freeze) if caught else float('nan'):.1f} s;"
          f" wall {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
