"""The user's frame: offset subtracted, ranges reported, suite clipped, config from a profile."""
import numpy as np
import pytest

from tracker_lite.config import ConfigError, make_config, with_overrides
from tracker_lite.hw.factory import make_env_for
from tracker_lite.run.evaluate import evaluate_suite
from tracker_lite.task.trajectory import from_angles
from tracker_lite.envs.user_frame import UserFrame
from tracker_lite.users.frame import hard_range
from tracker_lite.users.profile import save_profile, validate
from tracker_lite.users.ranges import apply_profile, check_fitting, clip_trajectory


def test_apply_profile_sets_limits_offset_range_participant(good_profile):
    prof = validate(good_profile())
    cfg = apply_profile(make_config("finger"), prof)
    assert (cfg.env.user, cfg.env.p_limit_kpa, cfg.env.zero_offset_deg, cfg.env.participant) == ("alice", 300.0, 0.5, "p1")
    assert (cfg.task.angle_min_deg, cfg.task.angle_max_deg) == (0.0, 40.0)      # reach -20..45 covers 0..40
    d = good_profile()
    d["reachable_range_deg"], d["p_limit_kpa"], d["rig"]["participant"] = [5.0, 30.0], [200.0, 180.0], "p3"
    cfg = apply_profile(make_config("finger"), validate(d))
    assert (cfg.task.angle_min_deg, cfg.task.angle_max_deg) == (7.0, 28.0) and cfg.env.p_limit_kpa == 180.0
    assert apply_profile(cfg, validate(d)) == cfg                               # idempotent


def test_apply_profile_refusals(good_profile):
    with pytest.raises(ConfigError, match="--preset finger"):
        apply_profile(make_config("default"), validate(good_profile()))
    d = good_profile()
    d["reachable_range_deg"], d["rest_angle_deg"] = [30.0, 38.0], 35.0
    with pytest.raises(ConfigError, match="leaves only"):
        apply_profile(make_config("finger"), validate(d))


def test_the_profiles_fitting_is_the_default_and_another_is_refused(good_profile):
    """A zero offset belongs to one fitting of the glove: on the simulator, runs default to that fitting."""
    prof = validate(good_profile())                                            # calibrated in the first fitting
    cfg = apply_profile(make_config("finger"), prof)
    assert cfg.env.reattach_seed == -1
    check_fitting(cfg, prof)
    with pytest.raises(ConfigError, match=r"re-fitting 4.*--reattach 4"):
        check_fitting(with_overrides(cfg, {"env.reattach_seed": 4}), prof)
    d = good_profile()
    d["rig"]["reattach_seed"] = 3                                              # re-zeroed by a fine-tune in fitting 3
    prof = validate(d)
    cfg = apply_profile(make_config("finger"), prof)
    assert cfg.env.reattach_seed == 3
    check_fitting(cfg, prof)
    with pytest.raises(ConfigError, match=r"measured in re-fitting 3.*simulates the first fitting.*calibrate"):
        check_fitting(with_overrides(cfg, {"env.reattach_seed": -1}), prof)
    d["rig"] = {"kind": "rig", "port": "/dev/ttyACM0"}                        # a real glove: no simulated fitting
    check_fitting(with_overrides(make_config("finger"), {"env.reattach_seed": 5}), validate(d))


def test_user_frame_subtracts_the_offset_and_reports_ranges(dirs, good_profile):
    save_profile(validate(good_profile()))
    cfg = apply_profile(make_config("finger"), validate(good_profile()))
    raw = make_env_for(with_overrides(cfg, {"env.user": ""}), seed=3)          # same simulator, no user frame
    env = make_env_for(cfg, seed=3)
    assert isinstance(env, UserFrame) and env.angle_range_deg == (0.0, 40.0) and env.safe_range_deg == (-25.0, 50.0)
    o_raw, _ = raw.reset(seed=1)
    o_usr, _ = env.reset(seed=1)
    assert np.isclose(o_usr[0], o_raw[0] - 0.5) and np.allclose(o_usr[1:], o_raw[1:])
    a = np.array([120.0, 0.0])
    s_raw, s_usr = raw.step(a)[0], env.step(a)[0]
    assert np.isclose(s_usr[0], s_raw[0] - 0.5) and np.allclose(s_usr[1:], s_raw[1:])
    assert env.p_limit_kpa == 300.0 and env.n_muscles == 2


def test_clip_trajectory():
    traj = from_angles("t", np.array([0.0, 10.0, 20.0, 30.0, 20.0, 10.0]))
    c = clip_trajectory(traj, 5.0, 25.0)
    assert np.allclose(c.angle_deg[:, 0], [5, 10, 20, 25, 20, 10])
    assert np.allclose(c.velocity_dps[:, 0], [0, 50, 100, 50, -50, -100])
    assert clip_trajectory(traj, -1.0, 31.0) is traj and "clipped" in c.source


def test_suite_is_clipped_into_a_narrow_user_range(dirs, good_profile):
    d = good_profile()
    d["reachable_range_deg"], d["rest_angle_deg"] = [8.0, 30.0], 15.0
    save_profile(validate(d))
    cfg = apply_profile(make_config("finger"), validate(d))
    logs = []
    res = evaluate_suite(cfg, "pid", "finger", limit_steps=40, logs=logs)
    assert len(res["trajectories"]) == 4 and np.isfinite(res["mean"])
    assert [g.mse for g in logs] == [r["mse"] for r in res["trajectories"]]        # logs= hands back each episode
    assert all(g.target_deg.min() >= 8.0 and g.target_deg.max() <= 30.0 for g in logs)
    with pytest.raises(ValueError):       # the same suite is refused (not clipped) by a plain env of that range
        from tracker_lite.task.suites import load_suite
        load_suite("finger", (10.0, 28.0))


def test_user_env_is_built_from_the_config_alone(dirs, good_profile):
    """The profile's frame travels in the config (apply_profile): the env factory reads no file."""
    prof = validate(good_profile())
    cfg = apply_profile(make_config("finger"), prof)                          # alice's profile is not saved
    env = make_env_for(cfg, seed=0)
    assert env.safe_range_deg == (cfg.env.hard_min_deg, cfg.env.hard_max_deg) == (-25.0, 50.0)
    assert env.zero_offset_deg == prof.zero_offset_deg


def test_realtime_training_under_the_supervisor_does_not_trip_at_the_reach(dirs, good_profile):
    """Exploring at the user's full limit drives the finger to its reach: the hard range must cover it."""
    from tracker_lite.envs.safety import SafetyWrapper
    d = good_profile()
    d["reachable_range_deg"] = [-25.5, 47.5]          # p1 at 300 kPa
    save_profile(validate(d))
    cfg = apply_profile(make_config("finger"), validate(d))
    env = SafetyWrapper(make_env_for(cfg, seed=0), log=lambda m: None)
    env.reset()
    for a in ([0.0, 300.0], [300.0, 0.0]):
        for _ in range(30):
            *_, truncated, info = env.step(np.array(a))
            assert not truncated, info.get("safe_state_message")


def test_rig_hard_range_covers_the_calibrated_reach(dirs, good_profile):

    save_profile(validate(good_profile()))                     # reach -20..45 deg
    assert hard_range("alice", (0.0, 40.0)) == (-25.0, 50.0)
    assert hard_range("alice", (10.0, 30.0)) == (-25.0, 50.0)
    d = good_profile()
    d["reachable_range_deg"], d["rest_angle_deg"] = [5.0, 30.0], 10.0
    save_profile(validate(d))
    assert hard_range("alice", (7.0, 28.0)) == (-3.0, 38.0)    # the target range +- 10 deg is wider here


def test_unequal_muscle_limits_say_the_smaller_applies_to_both(dirs, good_profile):
    from click.testing import CliRunner
    from tracker_lite.cli import main
    d = good_profile("erin")
    d["p_limit_kpa"] = [280.0, 220.0]
    save_profile(validate(d))
    res = CliRunner().invoke(main, ["eval", "--suite", "finger", "--user", "erin", "--controller", "pid",
                                    "--limit-steps", "20", "--json"])
    assert res.exit_code == 0, res.output
    assert "flexor 280 / extensor 220 kPa; the smaller, 220 kPa, applies to both" in res.output
    assert "user erin: limit 220 kPa" in res.output
