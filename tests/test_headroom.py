"""benchmarks/headroom.py: ILC's feedforward learns a repeated trajectory on the plant, and at zero it is the PID."""
import numpy as np

from tracker_lite.config import make_config
from tracker_lite.control import build_pid
from tracker_lite.envs.tracking import TrackingEnv
from tracker_lite.hw.factory import make_env_for
from tracker_lite.run.driver import run_episode
from tracker_lite.task import generate as g

from benchmark_scripts import load

headroom = load("headroom")
CFG = make_config("finger", {"env.participant": "p1"})
TRAJ = g.sine(80, 20.0, 10.0, 1.0, name="sine")


def test_ilc_tracks_its_trajectory_better_with_each_pass_than_the_pid_alone():
    one = headroom.learn(CFG, None, TRAJ, 1, 0.3, 1)[1]           # one pass: the PID with a zero feedforward
    many = headroom.learn(CFG, None, TRAJ, 8, 0.3, 1)[1]
    assert many < 0.7 * one


def test_with_no_feedforward_for_its_trajectory_it_is_the_pid_bit_for_bit():
    env = make_env_for(CFG, seed=3)
    logs = [run_episode(TrackingEnv(env, CFG.task), c, TRAJ, seed=3)
            for c in (build_pid(CFG, env=env), headroom.ILC(build_pid(CFG, env=env), {"other": np.ones((80, 1))}))]
    assert np.array_equal(logs[0].command_kpa, logs[1].command_kpa, equal_nan=True)
