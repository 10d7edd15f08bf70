"""The zero-offset procedure on a joint with friction (participant pf: a vented rest band of about 6 deg).

A one-sided vented rest confuses friction with a sensor offset; the rest band, approached from both sides, does
not. The truth is the simulator's sensor zero (params.sensor.zero_deg): reading = true angle + zero + noise.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tracker_lite.config import make_config
from tracker_lite.envs import make_env
from tracker_lite.envs.params import RAD, MountDraw
from tracker_lite.envs.safety import SafetyWrapper
from tracker_lite.users.calibrate import (Procedure, build_profile, measure_zero_offset, rezero, run_procedure,
                                          summary_lines)

LIMIT = 300.0


def pf_env(zero_deg: float = 0.0, seed: int = 3):
    env = make_env(make_config("finger", {"env.participant": "pf", "env.p_limit_kpa": LIMIT}).env, seed)
    if zero_deg:
        env.set_mount(MountDraw(zero_deg=zero_deg))          # a sensor offset and nothing else
    return env


def calibrate(env, rest_deg=None) -> dict:
    return run_procedure(SafetyWrapper(env, angle_range_deg=(-35.0, 95.0)), Procedure(LIMIT, rest_deg=rest_deg))


@pytest.mark.parametrize("true_zero", [0.0, 5.0, -5.0])
def test_calibration_estimates_the_true_offset_within_half_a_degree(true_zero):
    env = pf_env(true_zero)
    goniometer = env.sim.rest_angle() / RAD                    # the operator reads the finger, not the glove
    rec = calibrate(env, rest_deg=goniometer)
    assert abs(rec["zero_offset_deg"] - true_zero) < 0.5, (rec["zero_offset_deg"], true_zero)
    lo, hi = rec["rest_band_deg"]
    assert hi - lo > 5.0 and rec["rest_uncertainty_deg"] < 0.5
    # the band's centre is the friction-free rest (in the calibration frame)
    assert abs(rec["rest_angle_deg"] - goniometer) < 0.5
    assert abs(rec["closing_rest"]["shift_deg"]) < 1.0, rec["closing_rest"]["message"]


def test_without_a_goniometer_the_frame_is_the_sensors_and_friction_invents_no_offset():
    rec = calibrate(pf_env(0.0))
    assert abs(rec["zero_offset_deg"]) < 0.5, rec["closing_rest"]["message"]
    prof = build_profile("u", rec, {"kind": "simulator", "preset": "finger", "participant": "pf"}, 500.0)
    text = "\n".join(summary_lines(prof))
    assert "vented rest band" in text and "--rest-deg" in text, text


def _after_extensor(env, steps: int = 8):
    """Leave the sticking joint at the bottom of its band (a reset does not move it back)."""
    for _ in range(steps):
        env.step(np.array([0.0, 200.0]))
    env.reset()


def test_a_one_sided_rest_would_invent_an_offset():
    """What the procedure replaces: one vented rest after an extensor excursion reads the band's lower edge."""
    env = pf_env(0.0)
    rest = env.sim.rest_angle() / RAD
    _after_extensor(env)
    one_sided = measure_zero_offset(env, rest)
    assert one_sided["zero_offset_deg"] < -2.0, one_sided


@pytest.mark.parametrize("shift", [5.0, -5.0])
def test_rezero_finds_a_refitting_that_truly_shifts_the_sensor(shift):
    env = pf_env(0.0)
    rec = calibrate(env)
    prof = build_profile("u", rec, {"kind": "simulator", "preset": "finger", "participant": "pf"}, 500.0)
    refit = pf_env(0.0, seed=5)
    refit.set_mount(MountDraw(d_eps0=(0.01, -0.01), r_mult=(1.05, 0.95), zero_deg=shift))   # re-fitted glove
    _after_extensor(refit)
    z = rezero(refit, prof)
    assert z["rezeroed"] and abs(z["zero_offset_deg"] - (prof.zero_offset_deg + shift)) < 0.5, z["message"]
    assert "re-zeroed" in z["message"]


def test_rezero_keeps_the_offset_when_only_friction_moved_the_rest():
    env = pf_env(0.0)
    prof = build_profile("u", calibrate(env), {"kind": "simulator", "preset": "finger", "participant": "pf"}, 500.0)
    again = pf_env(0.0, seed=8)
    _after_extensor(again)                                     # the joint now rests at the band's lower edge
    z = rezero(again, prof)
    assert not z["rezeroed"] and z["zero_offset_deg"] == prof.zero_offset_deg, z["message"]
    assert "kept" in z["message"] and abs(z["proposed_offset_deg"]) < 0.5


def test_an_older_profile_without_a_band_is_explained_up_to_half_the_band():
    env = pf_env(0.0)
    prof = build_profile("u", calibrate(env), {"kind": "simulator", "preset": "finger", "participant": "pf"}, 500.0)
    old = replace(prof, rest_band_deg=None, rest_uncertainty_deg=None)
    old.rest_angle_deg = prof.rest_angle_deg - 3.0              # an old one-sided rest at the band's lower edge
    z = rezero(pf_env(0.0, seed=9), old)
    assert not z["rezeroed"] and "half the band" in z["message"], z["message"]
