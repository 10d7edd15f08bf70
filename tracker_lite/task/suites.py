"""Evaluation suites: the shipped trajectory files of the paper's two experiments."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .generate import training_set
from .trajectory import Trajectory, load_csv
from ..resources import shipped_dir

SUITES = {
    "manip": ("manip/*.csv", "manip"),                    # experiment I: ten files, two-link manipulator
    "finger": (("slow.csv", "faster.csv", "fast.csv", "step.csv"), "finger"),   # experiment II
}
SUITE_PRESET = {"manip": "manip", "finger": "finger"}     # the config preset each suite is run with
TRAIN_SET_SIZE = 200                                      # targets in a seeded training set


def trajectories_dir() -> Path:
    """The trajectory folder: $TRACKER_LITE_TRAJECTORIES, else the one shipped with the package (resources.py)."""
    env = os.environ.get("TRACKER_LITE_TRAJECTORIES")
    if env:
        if not (Path(env) / "manip").is_dir():
            raise FileNotFoundError(f"TRACKER_LITE_TRAJECTORIES={env}: no manip/ folder there; point it at a "
                                    "folder laid out like the shipped trajectories/, or unset it")
        return Path(env)
    return shipped_dir("trajectories")


def suite_files(name: str) -> list[Path]:
    """The CSV files of suite `name`, in table order."""
    if name not in SUITES:
        raise ValueError(f"unknown suite {name!r}: choose from {', '.join(SUITES)}")
    root = trajectories_dir()
    spec = SUITES[name][0]
    files = sorted(root.glob(spec)) if isinstance(spec, str) else [root / f for f in spec]
    missing = [str(f) for f in files if not f.is_file()]
    if not files or missing:
        raise FileNotFoundError(f"suite {name!r}: missing trajectory files {missing or spec} under {root}")
    return files


def load_suite(name: str, angle_range_deg=None, max_speed_dps: float = 400.0) -> list[Trajectory]:
    """Load every trajectory of suite "manip" (trajectories/manip/*.csv) or "finger" (slow, faster, fast, step)."""
    return [load_csv(f, angle_range_deg, max_speed_dps) for f in suite_files(name)]


def suite_for(cfg) -> str:
    """The evaluation suite of a config's simulator preset (finger -> finger suite, else manip)."""
    return "finger" if cfg.env.preset == "finger" else "manip"


def training_kind(cfg) -> str:
    """The kind of training targets (task/generate.py, training_set) a config trains on: its suite's, except the
    residual controller on the manipulator, which trains on "kinds" (random moves, steps, triangles, sines).

    The residual acts only inside the envelope of its training targets. On the paper's random moves that envelope
    holds no jump and no fast ramp, so on the manipulator's steps and its 100 deg/s ramp the residual was the PID
    (suite 0.97-0.99 x the PID over seeds 0-4; on "kinds" 0.65-0.87: docs/results.md, the residual controller). The
    finger's human-like targets already move like its suite: there "kinds" tied (typed mean 0.89 both)."""
    if cfg.ac.controller == "tracker+pid" and suite_for(cfg) == "manip":
        return "kinds"
    return suite_for(cfg)


def training_trajectories(cfg, seed: int) -> list[Trajectory]:
    """The seeded training-target set for the config's controller, preset and angle range, one episode each."""
    return training_set(np.random.default_rng([seed, 11]), training_kind(cfg), TRAIN_SET_SIZE,
                        cfg.env.episode_steps + 1, cfg.task.angle_min_deg, cfg.task.angle_max_deg)
