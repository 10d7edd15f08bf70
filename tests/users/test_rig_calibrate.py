"""Calibration over a real pty: the emulated finger rig behind docs/protocol.md, with the safety wrapper."""
import numpy as np

from tracker_lite.config import make_config
from tracker_lite.envs.safety import SafetyWrapper
from tracker_lite.hw.emulator import Emulator, make_plant
from tracker_lite.hw.rig_env import open_rig_env
from tracker_lite.users.calibrate import Procedure, build_profile, run_procedure
from tracker_lite.users.profile import validate


def test_calibration_over_the_emulated_rig():
    cfg = make_config("finger", {"env.participant": "p2", "env.p_limit_kpa": 300.0})
    plant = make_plant(cfg.env, 0)
    true_lo, true_hi = plant.env.reachable_range_deg(300.0)          # the simulator inside the emulator
    emu = Emulator(plant, speed=5.0, seed=0, p_ceiling_kpa=400.0,     # watchdog 300 ms of wall time, not 60:
                   watchdog_ms=1500).start()                        # a calibration test, not a scheduling one
    try:
        rig = open_rig_env(emu.path, cfg, angle_range_deg=(-30.0, 90.0), safe_range_deg=(-35.0, 95.0),
                           log=lambda m: None)
        env = SafetyWrapper(rig, log=lambda m: None)
        try:
            rec = run_procedure(env, Procedure(300.0, levels=6, hold_steps=3, settle_steps=10, rest_samples=5,
                                               dither_cycles=4))
        finally:
            env.close()
    finally:
        emu.close()
    prof = build_profile("rig-user", rec, {"kind": "rig", "port": "pty"}, 400.0)
    validate(prof.to_dict())
    lo, hi = prof.reachable_range_deg
    assert lo < prof.rest_angle_deg - 10 and hi > prof.rest_angle_deg + 10
    assert abs(lo - true_lo) < 2.5 and abs(hi - true_hi) < 2.5, (lo, hi, true_lo, true_hi)   # shortened procedure
    assert all(np.isfinite(prof.hysteresis_deg)) and rec["period_s"] == 0.1
