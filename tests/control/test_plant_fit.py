"""The plant fit: it recovers a known simulated finger from a logged episode, and tune-pid keeps the rig search's
gains when the fitted plant's are worse on the rig."""
import numpy as np
import pytest

import tracker_lite.control.tune_rig as tune_rig
from tracker_lite.config import make_config
from tracker_lite.control import plant_fit as pf
from tracker_lite.envs import make_env
from tracker_lite.envs.finger_env import FingerEnv
from tracker_lite.envs.params import RAD
from tracker_lite.envs.safety import SafetyWrapper
from tracker_lite.run.driver import run_episode


def _pair(effort: float) -> np.ndarray:
    return np.array([20.0 + max(effort, 0.0), 20.0 + max(-effort, 0.0)])


def _log(env, pressures) -> dict:
    """One logged segment as RigClock keeps it: the reading at the reset and after every applied pressure."""
    obs, _ = env.reset()
    y, u = [float(obs[0])], []
    for a in pressures:
        obs, *_ = env.step(a)
        y.append(float(obs[0]))
        u.append(np.asarray(a, np.float64))
    return {"phase": "search", "y": y, "u": u}


def test_the_fit_recovers_a_known_finger_from_a_noisy_log():
    """Holds as the feedforward experiment makes them, then 10 s of moves, read by the noisy glove (0.5 deg):
    stiffness, rest angle, stiction band and glove lag come back within tolerances that matter for the gains.
    k_j within 5 %: the static map's slope (kff) then errs by half the search's finest step (x1.1); theta_r
    within 0.5 deg, the glove's noise: the feedforward's centre that far off costs under 0.25 deg^2; the band
    within 20 % (the bands drawn span 0.5-15 deg, 30x); the lag within 10 ms, a tenth of the control period."""
    true = dict(pf.centre(), k_j=0.042, theta_r=18 * RAD, band_deg=5.0, latency_s=0.05)
    params, draw = pf.plant_params(true)
    env = FingerEnv(params, p_limit_kpa=300.0, sensor_noise=True, seed=3, participant_draw=draw)
    k = np.arange(100)
    holds = [_pair(e) for e in (0, 60, 120, 0, -60, -120, 0) for _ in range(20)]
    moves = [_pair(e) for e in 80 * np.sin(2 * np.pi * k / 25) + 40 * np.sign(np.sin(2 * np.pi * k / 40))]
    free = ("k_j", "theta_r", "band_deg", "latency_s")
    fit = pf.fit_plant([_log(env, holds), _log(env, moves)], 0.1, max_evals=60, free=free)
    v = fit["values"]
    assert v["k_j"] == pytest.approx(true["k_j"], rel=0.05)
    assert abs(v["theta_r"] - true["theta_r"]) / RAD < 0.5
    assert v["band_deg"] == pytest.approx(true["band_deg"], rel=0.2)
    assert abs(v["latency_s"] - true["latency_s"]) < 0.010
    assert fit["mse_deg2"] < 0.5 < fit["start_mse_deg2"]          # the glove's noise alone is 0.25 deg^2


def test_the_unit_cube_maps_both_ways():
    names = tuple(p[0] for p in pf.FIT_PARAMS)
    x = np.linspace(0.05, 0.95, len(names))
    assert pf.to_unit(pf.to_values(x, names), names) == pytest.approx(x)


def test_plant_fit_gains_that_lose_on_the_rig_are_not_kept(monkeypatch):
    """The fitted plant's search hands back gains that ring: the rig's confirmation runs keep the rig search's."""
    cfg = make_config("finger", {"env.participant": "pf"})
    wild = {"kp": 60.0, "ki": 400.0, "kd": 0.0, "kff": 5.0, "kv": 0.0, "ff_center_deg": 20.0, "floor_kpa": 20.0}
    monkeypatch.setattr(tune_rig, "search_fitted", lambda *a, **k: {
        "gains": wild, "refine": {"mse_before": 1.0, "mse_after": 1.0, "evaluations": 1}})
    env = SafetyWrapper(make_env(cfg.env, 0), log=lambda m: None)
    rec = tune_rig.tune_relay(cfg, env, run_episode, rig_s=120.0, log=lambda s: None, max_evals=2, fit_evals=3)
    fit = rec["plant_fit"]
    assert fit["candidate_runs"] and len(fit["candidate_runs"]) == len(fit["incumbent_runs"])
    assert rec["search"] == fit["kept"] == "rig search" and rec["gains"]["kp"] != wild["kp"]
    assert rec["complete"] and rec["rig_s_used"] <= 120.0
