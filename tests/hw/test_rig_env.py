"""RigEnv over a pty: the simulator's API, ARM with the user's limits, one CMD per TELEM, VENT on exit."""
from __future__ import annotations

import numpy as np
import pytest

from tracker_lite.envs.safety import SafeStateError, SafetyWrapper
from tracker_lite.hw import protocol as P
from tracker_lite.hw.emulator import EnvPlant
from tracker_lite.hw.rig_env import TTL_MS, open_rig_env


def test_happy_path_arm_loop_and_vent_on_exit(rig):
    emu, env = rig
    assert (env.n_joints, env.n_muscles, env.period_s) == (1, 2, 0.1)
    assert env.p_limit_kpa == 300.0 and env.angle_range_deg == (-25.0, 40.0)
    obs, info = env.reset()
    arm = [m for _, _, m in emu.received if isinstance(m, P.Arm)]
    assert arm == [P.Arm((3000, 3000), (-3500,), (5000,), (2000, 2000))]   # user's limits, hard range, slew
    assert obs.shape == (4,) and obs.dtype == np.float64 and info["t_s"] == 0.0
    for _ in range(10):
        obs, reward, terminated, truncated, info = env.step(np.array([150.0, 30.0]))
        assert reward == 0.0 and not terminated and not truncated
    assert np.isnan(info["true_angle_deg"]).all() and info["t_s"] == pytest.approx(1.0, abs=0.11)
    cmds = [m for _, _, m in emu.received if isinstance(m, P.Cmd)]
    assert len(cmds) == 10 and all(c.ttl_ms == TTL_MS and c.pressure == (1500, 300) for c in cmds)
    assert obs[2:] == pytest.approx([150.0, 30.0], abs=5.0)            # pressures in kPa
    assert env.timing()["n"] == 10
    env.close()
    emu_state = emu.snapshot()                     # (the 60 ms watchdog at speed 5 may have vented first)
    assert not emu_state["armed"] and emu_state["faults"] & P.F_VENT_REQUESTED
    assert isinstance(emu.received[-1][2], P.Vent)


def test_velocity_from_successive_angles_and_device_time(rig):
    emu, env = rig
    prev, _ = env.reset()
    prev_t = 0.0
    for _ in range(6):
        obs, _, _, _, info = env.step(np.array([200.0, 0.0]))
        dt = info["t_s"] - prev_t
        assert obs[1] == pytest.approx((obs[0] - prev[0]) / dt, rel=1e-6, abs=1e-6)
        prev, prev_t = obs, info["t_s"]
    assert obs[1] > 0                                                   # flexor drives flexion


def test_reset_after_a_clean_episode_vents_settles_and_arms_again(rig):
    emu, env = rig
    env.settle_s = 0.3
    env.reset()
    env.step(np.array([100.0, 0.0]))
    env.reset()
    kinds = [type(m).__name__ for _, _, m in emu.received if not isinstance(m, P.Ping)]
    assert kinds == ["Arm", "Cmd", "Vent", "Arm"]


def test_safety_wrapper_never_re_arms_after_a_fault(rig):
    emu, env = rig
    safe = SafetyWrapper(env, log=lambda m: None)
    safe.reset()
    emu.inject(P.F_ANGLE_SENSOR)
    for _ in range(5):
        *_, truncated, info = safe.step([100.0, 0.0])
        if truncated:
            break
    assert info["safe_state"] == "fault"
    emu.inject(0)
    with pytest.raises(SafeStateError, match="acknowledge"):
        safe.reset()
    assert sum(isinstance(m, P.Arm) for _, _, m in emu.received) == 1   # no second ARM was sent
    safe.acknowledge()
    safe.reset()                                                         # the operator's re-arm
    assert emu.snapshot()["armed"]


def test_after_a_device_reset_the_operator_can_recover(rig):
    emu, env = rig
    safe = SafetyWrapper(env, log=lambda m: None)
    safe.reset()
    emu.reboot()
    *_, truncated, info = safe.step([50.0, 0.0])
    if not truncated:
        *_, truncated, info = safe.step([50.0, 0.0])
    assert info["safe_state"] == "device_reset" and not emu.snapshot()["armed"]
    safe.acknowledge()                                                   # takes the new boot_id
    safe.reset()
    assert emu.snapshot()["armed"] and env.boot_id == emu.fw.boot_id


def test_the_real_simulator_behind_the_emulator(emulators, cfg):
    from tracker_lite.envs import make_env
    emu = emulators(EnvPlant(make_env(cfg.env, 0)))
    env = open_rig_env(emu.path, cfg, log=lambda m: None)
    try:
        obs, _ = env.reset()
        for _ in range(10):
            obs, *_ = env.step(np.array([250.0, 0.0]))
        assert obs[0] > -25.0 and np.isfinite(obs).all()
    finally:
        env.close()


@pytest.mark.parametrize("fault", ["bad_frames", "write_timeout"])
def test_operator_recovery_after_a_link_fault(rig, fault):
    from faults import fill_output
    emu, env = rig
    safe = SafetyWrapper(env, log=lambda m: None)
    safe.reset()
    if fault == "bad_frames":
        emu.write_raw(b"\x05\x01\x02\x00" * 12)
    else:
        emu.set_reading(False)
        fill_output(emu.path)
    for _ in range(5):
        *_, truncated, info = safe.step([80.0, 10.0])
        if truncated:
            break
    assert info["safe_state"] == fault
    emu.set_reading(True)
    safe.acknowledge()                         # reconnects (write timeout) or re-handshakes
    safe.reset()
    for _ in range(5):
        *_, truncated, info = safe.step([80.0, 10.0])
        assert not truncated, info
    assert emu.snapshot()["armed"]
