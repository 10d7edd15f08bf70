"""Tuning on a known first-order plant: the relay test finds its limit cycle, refinement lowers the MSE."""
import numpy as np
import pytest

from tracker_lite.config import make_config
from tracker_lite.control.pid import PIDGains
from tracker_lite.control.tune import (GuardedPID, TuningStopped, identify_feedforward, relay_experiment, tune_pid,
                                       ultimate_gain_sweep)
from tracker_lite.control.tune_rig import tune_relay
from tracker_lite.envs.safety import SafetyWrapper
from tracker_lite.run.driver import run_episode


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


class FaultyPlant(Plant):
    """The plant's link fails at step `fail_at` (counted over the whole tuning), as a rig's would."""

    def __init__(self, fail_at: int):
        self.steps, self.fail_at = 0, fail_at

    def step(self, a):
        self.steps += 1
        if self.steps == self.fail_at:
            raise OSError("serial port vanished")
        return super().step(a)


def test_relay_tuning_keeps_to_the_limit_range_and_rig_time():
    cfg = make_config("manip", {"env.p_limit_kpa": 150.0})
    plant = Plant()
    sent = []
    inner_step = plant.step
    plant.step = lambda a: (sent.append(np.asarray(a, float)), inner_step(a))[1]
    env = SafetyWrapper(plant, p_limit_kpa=150.0)
    saved = []
    rec = tune_relay(cfg, env, run_episode, rig_s=60.0, log=lambda s: None, on_progress=saved.append)
    assert rec["complete"] and rec["method"] == "relay" and rec["rig_s_used"] <= 60.0
    assert np.max(sent) <= 150.0 + 1e-9 and env.counters["safe_states"] == 0
    assert rec["refine"]["mse_after"] <= rec["refine"]["mse_before"]
    assert saved and saved[-1]["gains"] == rec["gains"]                    # every kept candidate was handed out


def test_a_fault_in_the_refinement_vents_and_keeps_the_best_gains():
    identification = 7 * 20 + 20 + 120                     # steps of the holds and the relay test
    env = SafetyWrapper(FaultyPlant(fail_at=identification + 5 * 99 + 250))   # after the start (2 runs), its back-offs
    saved = []
    rec = tune_relay(make_config("manip"), env, run_episode, rig_s=300.0, log=lambda s: None, on_progress=saved.append)
    assert not rec["complete"] and rec["refine"]["stopped_by"] == "safe_state: exception"
    assert env.latched is not None and env.counters["safe_states"] == 1          # vented once, latched
    assert rec["gains"] == saved[-1]["gains"] and rec["refine"]["evaluations"] >= 2


def test_a_fault_before_any_gains_stops_the_tuning():
    with pytest.raises(TuningStopped):
        tune_relay(make_config("manip"), SafetyWrapper(FaultyPlant(fail_at=30)), run_episode, log=lambda s: None)


def test_a_candidate_that_leaves_the_range_gives_up_and_relaxes():
    pid = GuardedPID(PIDGains(kp=2.0, floor_kpa=25.0), 1, 2, 300.0, 0.1, bounds=(0.0, 40.0))
    pid.reset()
    assert pid.act(np.array([20.0, 0.0, 0, 0]), np.array([30.0, 0.0])).max() > 25.0
    assert list(pid.act(np.array([41.0, 0.0, 0, 0]), np.array([30.0, 0.0]))) == [25.0, 25.0]
    assert pid.gave_up and list(pid.act(np.array([20.0, 0.0, 0, 0]), np.array([30.0, 0.0]))) == [25.0, 25.0]


def test_the_pid_maths_and_search_do_not_import_the_episode_driver():
    """DESIGN.md section 1: control/ sits below run/; tuning gets its rollout function from the caller."""
    import ast
    from pathlib import Path

    import tracker_lite.control.pid as pid_mod
    import tracker_lite.control.tune as tune_mod
    import tracker_lite.control.tune_rig as rig_mod
    for mod in (pid_mod, tune_mod, rig_mod):
        tree = ast.parse(Path(mod.__file__).read_text(encoding="utf-8"))
        names = [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
        names += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
        assert not [m for m in names if m.startswith(("run", "..run", "tracker_lite.run"))], (mod.__name__, names)


def test_a_fault_while_scoring_the_start_keeps_the_best_start():
    identification = 7 * 20 + 20 + 120
    for fail_at in (identification + 50, identification + 2 * 99 + 50):      # the start's score, a back-off's
        env, saved = SafetyWrapper(FaultyPlant(fail_at=fail_at)), []
        rec = tune_relay(make_config("manip"), env, run_episode, log=lambda s: None, on_progress=saved.append)
        assert not rec["complete"] and rec["refine"]["stopped_by"] == "safe_state: exception"
        assert rec["gains"] == rec["start_gains"] == saved[-1]["gains"] and env.counters["safe_states"] == 1
