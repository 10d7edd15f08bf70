"""Tuning on a known first-order plant: the relay test finds its limit cycle, refinement lowers the MSE."""
import numpy as np
import pytest

from tracker_lite.config import make_config
from tracker_lite.control.pid import PIDGains
from tracker_lite.control.tune import identify_feedforward, relay_experiment, tune_pid, ultimate_gain_sweep
from tracker_lite.run.rollout import run_episode


class Plant:
    """theta_{t+1} = theta_t + 0.5 (0.2 (p_f - p_e) - theta_t): static gain 0.2 deg/kPa."""

    n_joints, n_muscles, period_s, p_limit_kpa, angle_range_deg = 1, 2, 0.1, 300.0, (-25.0, 40.0)

    def reset(self, seed=None, options=None):
        self.th = 0.0
        return np.array([0.0, 0.0, 0.0, 0.0]), {"true_angle_deg": np.array([0.0])}

    def step(self, a):
        a = np.clip(np.asarray(a, float), 0, 300)
        old, self.th = self.th, self.th + 0.5 * (0.2 * (a[0] - a[1]) - self.th)
        return np.array([self.th, (self.th - old) / 0.1, *a]), 0.0, False, False, {"true_angle_deg": np.array([self.th])}


def test_feedforward_recovers_static_gain():
    ff = identify_feedforward(Plant(), floor=20.0, p_lim=300.0)
    assert ff["kff"] == pytest.approx(5.0, rel=0.02)            # u = theta / 0.2
    assert abs(ff["ff_center_deg"]) < 0.2


def test_relay_finds_a_limit_cycle():
    env = Plant()
    ff = identify_feedforward(env, 20.0, 300.0)
    r = relay_experiment(env, 5.0, ff, 20.0, 300.0)
    assert r["ku_kpa_per_deg"] > 0 and r["tu_s"] >= 2 * env.period_s - 1e-9 and r["cycles"] >= 2


def test_sweep_finds_the_hand_computed_ultimate_gain():
    # P-only with feedforward: theta_{t+1} = 0.5 theta_t + 0.1 (u_ff + kp (sp - theta_t)), pole 0.5 - 0.1 kp.
    # It reaches -1 (sustained period-2 oscillation) at kp = 15: Ku = 15 kPa/deg, Tu = 2 periods = 0.2 s.
    env = Plant()
    ff = identify_feedforward(env, 20.0, 300.0)
    r = ultimate_gain_sweep(env, 5.0, ff, 20.0, 300.0)
    assert r["ku_kpa_per_deg"] == pytest.approx(15.0, rel=0.03)
    assert r["tu_s"] == pytest.approx(0.2, rel=0.05)
    assert r["last_stable_kpa_per_deg"] < r["ku_kpa_per_deg"]


def test_tune_pid_improves_on_zn():
    rec = tune_pid(make_config(), Plant, run_episode, budget_s=20.0, log=lambda s: None, max_evals=30)
    ref = rec["refine"]
    assert ref["mse_after"] <= ref["mse_before"] and ref["evaluations"] <= 31
    g = PIDGains.from_dict(rec["gains"])
    assert g.kp > 0 and rec["ultimate"]["ku_kpa_per_deg"] == pytest.approx(15.0, rel=0.03)
    assert rec["zn_gains"]["kp"] == pytest.approx(0.6 * rec["ultimate"]["ku_kpa_per_deg"])
