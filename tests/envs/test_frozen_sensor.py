"""A frozen angle reading on the finger, caught from the reading's calibrated noise when the commands cannot show it."""
from __future__ import annotations

import numpy as np
import pytest
from click.testing import CliRunner

from tracker_lite.cli import main
from tracker_lite.config import make_config
from tracker_lite.envs.plausibility import Response
from tracker_lite.envs.safety import SafetyWrapper
from tracker_lite.envs.tracking import TrackingEnv
from tracker_lite.hw.factory import make_env_for
from tracker_lite.run.controllers import build_controller
from tracker_lite.run.driver import run_episode
from tracker_lite.task.suites import load_suite
from tracker_lite.users.profile import load_profile
from tracker_lite.users.ranges import apply_profile

# an IMU glove's joint: 0.2 deg/kPa above 40 kPa, 6 deg of hysteresis, resting at 13.4 deg, read with 0.5 deg noise
NOISY = Response(gain_deg_per_kpa=0.2, dead_kpa=40.0, hysteresis_deg=6.0, rest_deg=13.4, noise_deg=0.5)


class Reader:
    """A 1-joint, 2-muscle env whose angle reading is whatever the test puts in `reading` (pressures held)."""

    n_joints, n_muscles, period_s, p_limit_kpa, angle_range_deg = 1, 2, 0.1, 300.0, (-25.0, 40.0)

    def __init__(self, response: Response):
        self.response, self.reading, self.k = response, response.rest_deg, 0

    def reset(self, seed=None, options=None):
        self.k = 0
        return np.array([self.reading, 0.0, 60.0, 0.0]), {"t_s": 0.0}

    def step(self, a):
        self.k += 1
        return np.array([self.reading, 0.0, 60.0, 0.0]), 0.0, False, False, {"t_s": 0.1 * self.k}

    def vent(self):
        pass

    def close(self):
        pass


def _steps_to_frozen(response: Response, readings) -> int | None:
    env = Reader(response)
    env.reading = float(readings[0])
    safe = SafetyWrapper(env, log=lambda m: None)
    safe.reset()
    for k, y in enumerate(readings[1:], start=1):
        env.reading = float(y)
        *_, truncated, info = safe.step([60.0, 0.0])
        if truncated:
            assert info["safe_state"] == "sensor_frozen" and "0.50 deg of noise" in info["safe_state_message"], info
            return k
    return None


@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_a_noisy_sensor_that_goes_quiet_is_frozen_at_steady_pressure(noise):
    """At steady pressure the commands say nothing; a live IMU reading still has its 0.5 deg of noise, a frozen one
    (exact, or with 0.05 deg) loses it: caught within 12 periods (1.2 s) of the freeze."""
    rng = np.random.default_rng(1)
    live = 14.0 + np.round(0.5 * rng.standard_normal(40) / 0.1) * 0.1
    frozen = live[-1] + noise * rng.standard_normal(30)
    at = _steps_to_frozen(NOISY, np.concatenate([live, frozen]))
    assert at is not None and 40 < at <= 40 + 12, at


def test_a_live_noisy_reading_at_steady_pressure_is_never_frozen():
    rng = np.random.default_rng(2)
    live = 14.0 + np.round(0.5 * rng.standard_normal(5000) / 0.1) * 0.1          # 500 s, quantised like the glove
    assert _steps_to_frozen(NOISY, live) is None


def test_a_quiet_sensor_is_not_held_to_a_noise_it_never_had():
    """An encoder (0.03 deg): a still reading is what a still joint gives; only the command test applies."""
    quiet = Response(**{**NOISY.__dict__, "noise_deg": 0.03})
    assert _steps_to_frozen(quiet, np.full(100, 14.0)) is None


class Freezer:
    """From step `at` on, the angle reading stays at its value then (plus `noise` deg)."""

    def __init__(self, env, at: int, noise: float):
        self.env, self.at, self.noise, self.k, self.held = env, at, noise, 0, None
        self.rng = np.random.default_rng(0)

    def __getattr__(self, name):
        return getattr(self.env, name)

    def reset(self, seed=None, options=None):
        self.k, self.held = 0, None
        return self.env.reset(seed=seed, options=options)

    def step(self, a):
        obs, r, term, trunc, info = self.env.step(a)
        self.k += 1
        if self.k >= self.at:
            self.held = float(obs[0]) if self.held is None else self.held
            obs = obs.copy()
            obs[0] = self.held + self.noise * self.rng.standard_normal()
        return obs, r, term, trunc, info


def test_a_frozen_reading_under_a_slow_target_is_caught_within_1_s(tmp_path, monkeypatch):
    """p1 calibrated on the simulator, the tuned PID on slow.csv, the reading frozen at step 30: the PID's commands
    move the joint less than the calibrated hysteresis for over 2 s, yet the safe state comes within 1 s of device
    time of the joint leaving the frozen reading by 2 deg (it took 2.6 s from the commands alone)."""
    monkeypatch.setenv("TRACKER_LITE_CALIBRATION_DIR", str(tmp_path))
    monkeypatch.setenv("TRACKER_LITE_RUNS", str(tmp_path))
    res = CliRunner().invoke(main, ["calibrate", "--user", "u1", "--participant", "p1", "--yes"])
    assert res.exit_code == 0, res.output
    profile = load_profile("u1")
    assert [("noise_deg" in r) for r in profile.measured["rests"]] == [True] * 3     # each rest band's readings
    cfg = apply_profile(make_config("finger"), profile)
    assert 0.4 < cfg.env.response_noise_deg < 0.6                   # the glove's 0.5 deg, from its vented rests
    frame = make_env_for(cfg, None, 0)
    at = 30
    safe = SafetyWrapper(Freezer(frame, at, 0.0), log=lambda m: None)
    assert safe.sensor.response.noise_deg == cfg.env.response_noise_deg
    slow = load_suite("finger", frame.angle_range_deg, cfg.task.max_speed_dps)[0]
    assert slow.name.startswith("slow")
    log = run_episode(TrackingEnv(safe, cfg.task), build_controller("pid", cfg, env=frame), slow, 0)
    assert log.stopped_by == "sensor_frozen", log.stopped_by
    trip = log.steps_completed + 1
    true = np.asarray(log.true_angle_deg, float).reshape(-1)
    held = float(np.asarray(log.angle_deg, float).reshape(-1)[at])
    apart = next(k for k in range(at, trip + 1) if abs(true[k] - held) > 2.0)
    assert (trip - apart) * cfg.env.control_period_s <= 1.0, (at, apart, trip)


def test_the_reading_noise_pools_every_vented_rest():
    """A first rest whose 10 readings happened to vary little (0.30 deg) does not switch the noise test off for a
    0.5 deg glove: the rest bands' readings count too (RMS 0.46)."""
    from tests.users.conftest import _good_profile
    from tracker_lite.users.profile import validate
    from tracker_lite.users.ranges import reading_noise_deg
    d = _good_profile()
    d["measured"]["first_rest"] = {"t_s": 3.0, "reading_deg": 20.0, "std_deg": 0.30}
    d["measured"]["rests"] = [{"t_s": 9.0, "reading_deg": 20.1, "std_deg": 0.1, "band_deg": [19.0, 21.0],
                               "noise_deg": x} for x in (0.50, 0.49, 0.51)]
    assert reading_noise_deg(validate(d)) == pytest.approx(np.sqrt((0.09 + 0.25 + 0.2401 + 0.2601) / 4))
    d["measured"]["rests"] = [{"t_s": 9.0, "reading_deg": 20.1, "std_deg": 0.1}]    # older profiles: the first rest's
    assert reading_noise_deg(validate(d)) == pytest.approx(0.30)
    del d["measured"]["first_rest"]
    d["measured"]["rests"] = []
    assert reading_noise_deg(validate(d)) == 0.0


def test_without_a_user_the_simulators_own_reading_noise_is_used_and_none_when_it_is_off():
    from tracker_lite.config import EnvConfig
    from tracker_lite.envs import make_env
    assert SafetyWrapper(make_env(EnvConfig(preset="finger"), seed=0)).sensor.response.noise_deg == 0.5
    quiet = SafetyWrapper(make_env(EnvConfig(preset="finger", sensor_noise=False), seed=0))
    assert quiet.sensor.response.noise_deg == 0.0 and quiet.sensor.quiet_deg() is None   # no noise test
    obs, _ = quiet.reset()
    for _ in range(40):                                    # vented and still, read exactly: not frozen
        obs, _, _, truncated, info = quiet.step([0.0, 0.0])
        assert not truncated, info


def test_normal_use_on_the_sticking_glove_raises_no_sensor_alarm():
    """pf (a glove whose joint sticks), 1,500 steps of training-like acting and 1,500 of playing through the
    supervisor (benchmarks/sensor_check.py's false-alarm count, which runs 12,000 of each on p1-p3 and pf)."""
    from tests.benchmark_scripts import load
    out = load("sensor_check").false_alarms(make_config("finger", {"env.participant": "pf"}), 1500, 1)
    assert out["training"]["sensor"] == 0 and out["playing"]["sensor"] == 0, out
    assert out["training"]["steps"] >= 1500 and out["playing"]["steps"] >= 1500
