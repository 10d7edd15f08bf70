"""Rig tuning on a joint that sticks: the relay is enlarged until the joint cycles, step tests identify a model
when no relay cycles, and the tuning stops with a reason only when nothing within the limit moves the joint."""
import numpy as np
import pytest

import tracker_lite.control.tune_rig as tune_rig
from tracker_lite.config import make_config
from tracker_lite.control.tune import NoLimitCycle, NoStepResponse, fit_fopdt, identify_feedforward, simc_pid, step_test
from tracker_lite.control.tune_rig import relay_cycle, step_model, tune_relay
from tracker_lite.envs.safety import SafetyWrapper
from tracker_lite.run.driver import run_episode


class StickyPlant:
    """theta follows 0.5 (0.2 (p_f - p_e) - theta) per period, but only while the pull exceeds `stick` deg:
    a Coulomb joint that holds still under small efforts. `gain` 0 makes a joint nothing moves."""

    n_joints, n_muscles, period_s, p_limit_kpa, angle_range_deg = 1, 2, 0.1, 300.0, (-25.0, 40.0)

    def __init__(self, stick: float = 6.0, gain: float = 0.2):
        self.stick, self.gain, self.th, self.sent = stick, gain, 0.0, []

    def reset(self, seed=None, options=None):
        return np.array([self.th, 0.0, 0.0, 0.0]), {"true_angle_deg": np.array([self.th])}

    def step(self, a):
        a = np.clip(np.asarray(a, float), 0, 300)
        self.sent.append(a)
        pull = self.gain * (a[0] - a[1]) - self.th
        old = self.th
        if abs(pull) > self.stick:
            self.th += 0.5 * (pull - np.sign(pull) * self.stick)
        return np.array([self.th, (self.th - old) / 0.1, *a]), 0.0, False, False, {"true_angle_deg": np.array([self.th])}


def test_a_sticking_joint_gets_a_larger_relay_within_the_limit():
    env = StickyPlant(stick=10.0)
    ff = {"kff": 5.0, "ff_center_deg": 0.0}
    msgs = []
    relay, tries = relay_cycle(env, 5.0, ff, 20.0, 300.0, 20.0, 16.0, msgs.append, out_of_time=lambda: False)
    assert relay is not None, msgs
    assert [t["result"] for t in tries][0] == "no cycle" and tries[-1]["result"] == "cycle"
    assert relay["relay_kpa"] > 20.0 and np.max(env.sent) <= 300.0
    # the same relay test with the first relay only: the joint sticks
    with pytest.raises(NoLimitCycle):
        tune_rig.relay_experiment(StickyPlant(stick=10.0), 5.0, ff, 20.0, 300.0, 20.0, steps=120, skip=40)


class LagPlant:
    """First order plus dead time: theta_{k+1} = theta_k + (1 - a)(K u_{k-d} - theta_k), u = p_f - p_e."""

    n_joints, n_muscles, period_s, p_limit_kpa, angle_range_deg = 1, 2, 0.1, 300.0, (-25.0, 40.0)

    def __init__(self, k=0.2, tau=0.5, delay=3):
        self.k, self.a, self.d = k, np.exp(-0.1 / tau), delay
        self.th, self.u = 0.0, [0.0] * (delay + 1)

    def reset(self, seed=None, options=None):
        return np.array([self.th, 0.0, 0.0, 0.0]), {}

    def step(self, a):
        a = np.clip(np.asarray(a, float), 0, 300)
        self.u.append(a[0] - a[1])
        u = self.u[-1 - self.d]
        self.th += (1 - self.a) * (self.k * u - self.th)
        return np.array([self.th, 0.0, *a]), 0.0, False, False, {}


def test_step_test_recovers_a_first_order_plus_dead_time_model():
    env = LagPlant(k=0.2, tau=0.5, delay=3)
    ff = {"kff": 5.0, "ff_center_deg": 0.0}
    f = fit_fopdt(step_test(env, 5.0, ff, 20.0, 300.0, 40.0, 1.0, steps=40))
    assert f["k_deg_per_kpa"] == pytest.approx(0.2, rel=0.05)          # the 2 s settle before it is 98 % done
    assert f["tau_s"] == pytest.approx(0.5, rel=0.3)
    assert 0.2 <= f["theta_s"] <= 0.4                        # 3 periods of delay, sampled
    g = simc_pid(f["k_deg_per_kpa"], f["tau_s"], f["theta_s"], 0.1)
    assert g["kp"] > 0 and g["ki"] > 0 and g["kd"] >= 0
    # by hand: dead time 0.25 + half a period = 0.3 = tau_c; kp = 0.5 / (0.2 (0.3 + 0.3)), Ti = min(0.5, 2.4),
    # Td = 0.5 0.3 / (2 0.5 + 0.3)
    h = simc_pid(0.2, 0.5, 0.25, 0.1)
    assert h["kp"] == pytest.approx(0.5 / 0.12) and h["ki"] == pytest.approx(0.5 / 0.12 / 0.5)
    assert h["kd"] == pytest.approx(0.5 / 0.12 * 0.15 / 1.3)
    assert simc_pid(0.2, 0.5, 0.6, 0.1)["kp"] < h["kp"]          # a longer dead time: a gentler loop


def test_when_no_relay_cycles_the_step_tests_give_the_gains(monkeypatch):
    def never(*a, **k):
        raise NoLimitCycle("relay: no limit cycle (test)")
    monkeypatch.setattr(tune_rig, "relay_experiment", never)
    cfg = make_config("manip", {"env.p_limit_kpa": 300.0})
    env = SafetyWrapper(StickyPlant(stick=3.0), p_limit_kpa=300.0)
    rec = tune_relay(cfg, env, run_episode, rig_s=120.0, log=lambda s: None)
    assert rec["method"] == "step-fopdt-simc" and rec["rule"] == "simc" and rec["complete"]
    assert rec["step_model"]["k_deg_per_kpa"] > 0 and rec["gains"]["kp"] > 0
    assert len(rec["relay_tries"]) >= 2 and rec["rig_s_used"] <= 120.0
    assert rec["refine"]["mse_after"] <= rec["refine"]["mse_before"]


def test_a_joint_nothing_moves_stops_with_a_reason():
    env = StickyPlant(stick=5.0, gain=0.0)
    ff = {"kff": 5.0, "ff_center_deg": 0.0}
    with pytest.raises(NoStepResponse, match="a PID cannot hold this joint"):
        step_model(env, 5.0, ff, 20.0, 300.0, 40.0, (-25.0, 40.0), lambda s: None, out_of_time=lambda: False)
    assert np.max(env.sent) <= 300.0


def test_the_start_kp_is_held_to_the_static_map_when_stiction_shrinks_the_relay_cycle():
    # pf's relay: a 1.15 deg cycle under 40 kPa reads Ku 44 kPa/deg; its identified kff is 8.2 kPa/deg
    g = tune_rig.relay_start(44.3, 0.574, kff=8.17)
    assert g["kp"] == pytest.approx(tune_rig.KP_PER_KFF * 8.17) and g["kp"] < 0.33 * 44.3
    assert g["ki"] == pytest.approx(g["kp"] / (0.574 / 2)) and g["kd"] == pytest.approx(g["kp"] * 0.574 / 8)
    # a cycle large enough to read Ku right: the relay's rule stands
    assert tune_rig.relay_start(9.4, 0.5, kff=6.2)["kp"] == pytest.approx(0.33 * 9.4)
    assert tune_rig.relay_start(44.3, 0.574)["kp"] == pytest.approx(0.33 * 44.3)
