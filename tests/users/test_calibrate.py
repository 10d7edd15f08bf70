"""Calibration: the reachable range it finds vs the simulator's true one, drift correction, stops, refusals."""
import json

import numpy as np
import pytest
from click.testing import CliRunner

from tracker_lite.cli import main
from tracker_lite.config import make_config
from tracker_lite.envs import make_env
from tracker_lite.envs.range_gate import GateParams
from tracker_lite.envs.safety import SafetyWrapper
from tracker_lite.users.calibrate import CalibrationError, Procedure, build_profile, rezero, run_procedure
from tracker_lite.users.profile import load_profile, validate


@pytest.mark.parametrize("participant", ["p1", "p2", "p3"])
def test_cli_calibration_finds_the_true_range(dirs, participant):
    res = CliRunner().invoke(main, ["calibrate", "--user", f"u{participant}", "--participant", participant, "--yes",
                                    "--max-kpa", "300"])
    assert res.exit_code == 0, res.output
    prof = load_profile(f"u{participant}")
    env = make_env(make_config("finger", {"env.participant": participant, "env.p_limit_kpa": 300.0}).env, 0)
    true_lo, true_hi = env.reachable_range_deg(300.0)
    lo, hi = prof.reachable_range_deg
    assert abs(lo - true_lo) < 2.0 and abs(hi - true_hi) < 2.0, (prof.reachable_range_deg, (true_lo, true_hi))
    assert abs(prof.rest_angle_deg - env.sim.rest_angle() * 180 / np.pi) < 2.0
    assert prof.p_limit_kpa == [300.0, 300.0] and prof.device_ceiling_kpa == 500.0
    assert prof.rig["participant"] == participant and all(h > 0.5 for h in prof.hysteresis_deg)
    assert (dirs[0] / f"u{participant}-ramps.svg").read_text().startswith("<svg")
    assert "reachable range" in res.stdout and f"{lo:.2f}" in res.stdout


@pytest.mark.parametrize("seed", [1, 4])
def test_range_within_2_deg_after_reattachment_and_other_seeds(seed):
    cfg = make_config("finger", {"env.participant": "p3", "env.reattach_seed": seed})
    env = make_env(cfg.env, seed)
    rec = run_procedure(SafetyWrapper(env, angle_range_deg=(-35.0, 95.0)), Procedure(300.0))
    lo, hi = rec["ramps"][1]["top_angle_deg"], rec["ramps"][0]["top_angle_deg"]
    tlo, thi = env.reachable_range_deg(300.0)
    s, thn = env.params.sensor, env.params.joints[0].theta_n * 180 / np.pi
    read = lambda t: thn + s.gain * (t - thn) + s.zero_deg     # noqa: E731 - the glove's reading of a true angle
    # the first calibration takes the sensor's frame as its reference: compare readings
    assert abs(lo + rec["zero_offset_deg"] - read(tlo)) < 2.0 and abs(hi + rec["zero_offset_deg"] - read(thi)) < 2.0


class DriftingFinger:
    """A friction-free finger with a linear static map and a sensor that drifts linearly in time."""

    n_joints, n_muscles, period_s, p_limit_kpa = 1, 2, 0.1, 300.0
    angle_range_deg = (0.0, 40.0)

    def __init__(self, drift_dps=0.05, rest=20.0, kf=0.1, ke=0.08, drift_survives_reset=True):
        self.drift, self.rest, self.kf, self.ke = drift_dps, rest, kf, ke
        self.survives, self.t = drift_survives_reset, 0.0

    def reset(self, seed=None, options=None):          # a real glove's drift goes on; the simulator's IMU bias restarts
        if not self.survives:
            self.t = 0.0
        return self._obs(np.zeros(2)), {"t_s": self.t}

    def _obs(self, p):
        angle = self.rest + self.kf * p[0] - self.ke * p[1]
        return np.array([angle + self.drift * self.t, 0.0, p[0], p[1]])

    def step(self, a):
        self.t += self.period_s
        return self._obs(np.asarray(a, float)), 0.0, False, False, {"t_s": self.t}


def test_drift_is_corrected_by_the_rests():
    env = DriftingFinger(drift_dps=0.05)            # 3 deg per minute: a badly drifting glove
    rec = run_procedure(env, Procedure(300.0))
    lo, hi = rec["ramps"][1]["top_angle_deg"], rec["ramps"][0]["top_angle_deg"]
    frame = 0.05 * rec["rests"][0]["t_s"]          # the frame: the sensor's when the first rest band was read
    assert abs(lo - (20.0 - 24.0 + frame)) < 0.2 and abs(hi - (20.0 + 30.0 + frame)) < 0.2, (lo, hi, frame)
    assert rec["drift_deg"] > 2.0                   # it did drift, and the record says by how much
    # the offset is the closing re-zero's, read as finetune reads it: the drift by then (it went on after the ramps)
    closing = rec["closing_rest"]
    assert closing["t_s"] > rec["rests"][-1]["t_s"] and abs(rec["zero_offset_deg"] - 0.05 * (closing["t_s"] - rec["rests"][0]["t_s"])) < 0.05
    assert rec["zero_offset_deg"] > rec["offset_after_ramps_deg"] > 2.0
    up = rec["ramps"][0]["up"]
    assert np.allclose(up["angle_deg"], 20.0 + frame + 0.1 * np.array(up["command_kpa"]), atol=0.2)
    assert rec["ramps"][0]["hysteresis_deg"] < 0.2  # this finger has none


def test_zero_offset_is_the_reading_finetune_would_take():
    """A sensor whose drift restarts at each reset (the simulator's IMU bias): the offset for the episodes to come is
    the post-reset one, ~0, not the drift reached by the end of the ramps."""
    env = DriftingFinger(drift_dps=0.05, drift_survives_reset=False)
    rec = run_procedure(env, Procedure(300.0))
    assert rec["offset_after_ramps_deg"] > 2.0 and abs(rec["zero_offset_deg"]) < 0.5
    start = {"rest_angle_deg": rec["rest_angle_deg"], "zero_offset_deg": 0.0, "p_limit": 300.0,
             "rest_band": {"band_deg": rec["rest_band_deg"], "uncertainty_deg": rec["rest_uncertainty_deg"]}}
    again = rezero(DriftingFinger(0.05, drift_survives_reset=False), start)
    assert rec["zero_offset_deg"] == again["zero_offset_deg"] and not again["rezeroed"]


def test_operator_rest_reading_sets_the_zero_offset():
    env = DriftingFinger(drift_dps=0.0, rest=23.0)
    rec = run_procedure(env, Procedure(300.0, rest_deg=20.0))
    assert rec["rest_angle_deg"] == 20.0 and abs(rec["zero_offset_deg"] - 3.0) < 1e-9
    assert abs(rec["ramps"][0]["top_angle_deg"] - 50.0) < 1e-6     # 23 + 30 read, minus the 3 deg offset


def test_ramp_stops_at_the_angle_limit_and_lowers_that_limit():
    env = DriftingFinger(drift_dps=0.0)
    rec = run_procedure(env, Procedure(300.0, stop_range_deg=(-30.0, 40.0)))
    flex = rec["ramps"][0]
    assert flex["stopped_at_limit"] and flex["top_command_kpa"] < 300.0
    assert flex["top_angle_deg"] < 40.0 and max(flex["up"]["angle_deg"]) < 40.0
    assert not rec["ramps"][1]["stopped_at_limit"] and rec["ramps"][1]["top_command_kpa"] == 300.0
    prof = build_profile("x", rec, {"kind": "simulator"}, 500.0)
    assert prof.p_limit_kpa[0] == flex["top_command_kpa"]
    validate(prof.to_dict())


def test_safe_state_aborts_and_cli_writes_no_profile(dirs):
    env = make_env(make_config("finger", {"env.participant": "p1"}).env, 0)
    safe = SafetyWrapper(env, angle_range_deg=(-5.0, 40.0), log=lambda m: None)
    safe.gate = GateParams(margin_deg=0.0, lag_s=0.0, decel_dps2=1e12, ramp_deg=1e-9, kpa_per_deg=1e9)  # no brake:
    with pytest.raises(CalibrationError, match="safe range") as err:                                   # the hard trip
        run_procedure(safe, Procedure(300.0))
    assert err.value.safe_state == "angle_out_of_range"
    res = CliRunner().invoke(main, ["calibrate", "--user", "p1", "--participant", "p1", "--yes", "--angle-min", "-2",
                                    "--angle-max", "60"])
    assert res.exit_code == 0, res.output         # stop limits inside the hard range: stops, does not trip
    prof = load_profile("p1")
    assert prof.measured["ramps"][1]["stopped_at_limit"] and prof.reachable_range_deg[0] > -3.0   # IMU drift: +-1 deg


def test_limit_above_ceiling_is_refused_before_anything_moves(dirs):
    for kpa in ("501", "0", "-3", "nan"):
        res = CliRunner().invoke(main, ["calibrate", "--user", "alice", "--yes", "--max-kpa", kpa])
        assert res.exit_code != 0 and "device ceiling" in res.output, res.output
    assert not dirs[0].exists()


def test_prompts_ask_for_the_limit_and_a_confirmation(dirs):
    res = CliRunner().invoke(main, ["calibrate", "--user", "alice", "--participant", "p2"], input="250\nn\n")
    assert res.exit_code == 1 and "Pressure limit" in res.output and "Ramp the flexor" in res.output
    assert not (dirs[0] / "alice.json").exists()
    res = CliRunner().invoke(main, ["calibrate", "--user", "alice", "--participant", "p2"], input="250\ny\n")
    assert res.exit_code == 0, res.output
    d = json.loads((dirs[0] / "alice.json").read_text())
    assert d["p_limit_kpa"] == [250.0, 250.0] and d["user"] == "alice"


def test_rig_needs_explicit_limit_with_yes(dirs):
    res = CliRunner().invoke(main, ["calibrate", "--user", "alice", "--yes", "--port", "/dev/null-rig"])
    assert res.exit_code == 2 and "--max-kpa" in res.output, res.output     # refused before the port is opened
    res = CliRunner().invoke(main, ["calibrate", "--user", "alice", "--yes", "--max-kpa", "200", "--port", "/dev/null-rig"])
    assert res.exit_code == 1 and "/dev/null-rig" in res.output and not dirs[0].exists()


class WanderingFinger(DriftingFinger):
    """The glove's bias wanders (up, then back down through its start) and goes on across resets: no trend."""

    def __init__(self, amp=0.9, period_s=150.0, **kw):
        super().__init__(drift_dps=0.0, **kw)
        self.amp, self.w = amp, 2 * np.pi / period_s

    def _obs(self, p):
        obs = super()._obs(p)
        obs[0] += self.amp * np.sin(self.w * self.t)
        return obs


def test_a_wandering_glove_is_no_zero_offset_within_the_calibration():
    rec = run_procedure(WanderingFinger(), Procedure(300.0))
    c = rec["closing_rest"]
    assert abs(c["shift_deg"]) > 0.6                     # more than the two band measurements explain ...
    assert not c["session"]["steady"] and c["session"]["wander_deg"] > 0.3
    assert not c["rezeroed"] and rec["zero_offset_deg"] == 0.0, c["message"]      # ... but the glove wandered so


def test_a_steady_drift_is_followed_and_a_wander_is_not():
    from tracker_lite.users.calibrate import session_wander
    rests = [{"t_s": t, "reading_deg": 20.0 + 0.05 * t} for t in (10.0, 60.0, 110.0)]
    s = session_wander(rests, 160.0, 28.0)
    assert s["steady"] and s["wander_deg"] == pytest.approx(5.0)
    zig = [{"t_s": t, "reading_deg": y} for t, y in ((10.0, 20.0), (60.0, 20.4), (110.0, 19.9))]
    s = session_wander(zig, 160.0, 19.4)
    assert not s["steady"] and s["wander_deg"] == pytest.approx(0.4)


@pytest.mark.parametrize("old_band, rezeroed", [((19.0, 21.0), False), ((19.5, 20.5), True)])
def test_rezero_only_when_the_whole_band_moved(old_band, rezeroed):
    """The rest centre moved +1 deg either way; with the old band's upper edge where the new one is, only the lower
    edge moved: the joint now rests differently within its band, the sensor did not move."""
    start = {"rest_angle_deg": 20.0, "zero_offset_deg": 0.0, "p_limit": 300.0,
             "rest_band": {"band_deg": list(old_band), "uncertainty_deg": 0.05}}
    z = rezero(DriftingFinger(drift_dps=0.0, rest=21.0), start)
    assert abs(z["shift_deg"] - 1.0) < 0.05
    assert z["rezeroed"] is rezeroed and z["edges_moved_together"] is rezeroed, z["message"]
    assert z["zero_offset_deg"] == pytest.approx(1.0 if rezeroed else 0.0, abs=0.05)
