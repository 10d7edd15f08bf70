"""Rig tuning against rig noise and interruptions: a candidate kept on one lucky run is confirmed on a second,
and a tuning a safe state stopped (here the device's watchdog after the host stalled for 3 periods) goes on
from its best gains after the operator's acknowledge, without repeating its experiments."""
import time
from types import SimpleNamespace

import numpy as np
import pytest
from click.testing import CliRunner

import tracker_lite.control.tune_rig as tune_rig
from tracker_lite.cli import main
from tracker_lite.config import make_config
from tracker_lite.control.pid import PIDGains
from tracker_lite.control.tune import refine
from tracker_lite.control.tune_rig import resumable, tune_relay
from tracker_lite.envs.safety import SafetyWrapper
from tracker_lite.hw.emulator import Emulator, ToyPlant
from tracker_lite.hw.rig_env import open_rig_env
from tracker_lite.run.driver import run_episode
from tracker_lite.task.trajectory import from_angles

SPEED = 5.0                  # device seconds per wall second: the 300 ms watchdog is 60 ms of wall time


class Lucky:
    """A fake rollout: the start gains score 5; the start with kp x1.5 scores 1 on its first run and 20 on every
    later one (a loop that slipped luckily once); everything else scores 6."""

    def __init__(self):
        self.runs_of_big_kp = 0

    def __call__(self, tracking_env, pid, traj, seed=None):
        g = pid.gains
        if g == START.replace(kp=1.5):
            self.runs_of_big_kp += 1
            mse = 1.0 if self.runs_of_big_kp == 1 else 20.0
        elif g == START:
            mse = 5.0
        else:
            mse = 6.0
        return SimpleNamespace(mse=mse, n_steps=traj.n_steps)


START = PIDGains(kp=1.0, ki=1.0, kd=0.1, kff=1.0, floor_kpa=20.0)
ENV = SimpleNamespace(n_joints=1, n_muscles=2, period_s=0.1, p_limit_kpa=300.0, angle_range_deg=(0.0, 40.0))
TRAJ = from_angles("t", np.zeros(10))


@pytest.mark.parametrize("confirm, kept", [(1, True), (2, False)])
def test_a_lucky_run_is_kept_only_without_confirmation(confirm, kept):
    rollout = Lucky()
    best, info = refine(ENV, START, [TRAJ], 300.0, rollout, max_evals=40, start_mse=5.0, confirm=confirm)
    assert (best.kp == 1.5) is kept
    assert rollout.runs_of_big_kp == (1 if kept else 2)                  # confirmed once more, then dropped
    assert info["mse_after"] == (1.0 if kept else 5.0)


class StallOnce:
    """run_episode, but the host stalls for `stall_s` wall seconds once, in the middle of episode `at`."""

    def __init__(self, at: int, stall_s: float):
        self.at, self.stall_s, self.episodes = at, stall_s, 0

    def __call__(self, tracking_env, controller, traj, seed=None):
        self.episodes += 1
        if self.episodes == self.at:
            act, n = controller.act, [0]

            def slow(obs, tau):
                n[0] += 1
                if n[0] == 30:
                    time.sleep(self.stall_s)
                return act(obs, tau)
            controller.act = slow
        return run_episode(tracking_env, controller, traj, seed)


def test_a_host_stall_stops_the_tuning_and_resume_finishes_it(monkeypatch):
    cfg = make_config()
    emu = Emulator(ToyPlant(), speed=SPEED, seed=0).start()
    try:
        env = SafetyWrapper(open_rig_env(emu.path, cfg, log=lambda m: None), log=lambda m: None)
        with env:
            stall = StallOnce(at=2, stall_s=4 * 0.1 / SPEED)                  # 4 periods: past the watchdog
            rec = tune_relay(cfg, env, stall, rig_s=80.0, log=lambda s: None)
            assert not rec["complete"] and rec["refine"]["stopped_by"] in ("safe_state: nack", "safe_state: fault")
            assert "device watchdog" in [cause for _, cause in emu.fw.vent_log]      # the device vented by itself
            assert resumable(rec) is None and rec["rig_s_used"] < 80.0
            used = rec["rig_s_used"]

            def again(*a, **k):
                raise AssertionError("a resumed tuning repeated its experiments")
            monkeypatch.setattr(tune_rig, "identify_feedforward", again)
            monkeypatch.setattr(tune_rig, "relay_cycle", again)
            done = rec
            for attempt in range(1, 4):    # a loaded CI host can starve a 60 ms watchdog again: the operator resumes
                env.acknowledge()                                              # the operator's decision
                done = tune_relay(cfg, env, run_episode, rig_s=80.0, log=lambda s: None, resume=dict(done))
                assert done["resumed"] == attempt and done["feedforward"] == rec["feedforward"]
                if done["complete"]:
                    break
                assert done["refine"]["stopped_by"].startswith("safe_state"), done["refine"]
        assert done["complete"], done["refine"]
        assert used < done["rig_s_used"] <= 80.0                               # both parts count against --minutes
        assert done["refine"]["evaluations"] >= 1
    finally:
        emu.close()


def test_resume_refuses_a_record_it_cannot_go_on_with():
    assert "ended" in resumable({"method": "relay", "complete": True, "feedforward": {}, "start_gains": {}})
    assert "relay" in resumable({"method": "sweep", "complete": False})
    with pytest.raises(ValueError, match="cannot resume"):
        tune_relay(make_config(), ENV, run_episode, resume={"method": "relay", "complete": True})


def test_tune_pid_resume_without_a_stopped_tuning_says_what_to_do(tmp_path):
    res = CliRunner().invoke(main, ["tune-pid", "--preset", "finger", "--method", "relay", "--resume",
                                    "--run-dir", str(tmp_path)])
    assert res.exit_code == 2 and "cannot be resumed: no gains file" in res.output, res.output
    assert "without --resume" in res.output
