"""A tiny deterministic env with the FingerEnv contract, for rollout tests without the simulator."""
import numpy as np
import pytest


class FakeEnv:
    """One joint, two muscles: theta_{t+1} = theta_t + rate * (gain * (p_f - p_e) - theta_t); no noise."""

    n_joints, n_muscles, period_s, p_limit_kpa = 1, 2, 0.1, 300.0
    angle_range_deg = (-25.0, 40.0)

    def __init__(self, gain=0.2, rate=0.5, start_deg=0.0):
        self.gain, self.rate, self.start = gain, rate, start_deg
        self.actions = []

    def _obs(self, vel):
        return np.array([self.theta, vel, self.p[0], self.p[1]])

    def reset(self, seed=None, options=None):
        self.theta, self.p = self.start, np.zeros(2)
        self.actions = []
        return self._obs(0.0), {"true_angle_deg": np.array([self.theta])}

    def step(self, action):
        a = np.clip(np.asarray(action, float), 0, self.p_limit_kpa)
        self.actions.append(a.copy())
        old = self.theta
        self.theta = old + self.rate * (self.gain * (a[0] - a[1]) - old)
        self.p = a
        return self._obs((self.theta - old) / self.period_s), 0.0, False, False, {"true_angle_deg": np.array([self.theta])}


@pytest.fixture
def fake_env():
    return FakeEnv()
