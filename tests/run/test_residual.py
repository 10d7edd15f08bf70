"""The residual controller (ac.controller tracker+pid): the PID at zero updates, bounded, and what it records."""
import numpy as np
import pytest

from tracker_lite.config import make_config
from tracker_lite.control import build_pid
from tracker_lite.control.pid import PIDGains, PIDLaw
from tracker_lite.envs.spaces import kpa_to_action
from tracker_lite.envs.tracking import TrackingEnv
from tracker_lite.hw.factory import make_env_for
from tracker_lite.model.agent import Agent, pid_states_along
from tracker_lite.nn.tree import flatten
from tracker_lite.run.controllers import build_controller, residual_base
from tracker_lite.run.driver import run_episode, training_trajectories
from tracker_lite.run.policy import SNAPSHOT, PolicyController, policy_from_run, save_snapshot
from tracker_lite.task import generate as g

CFG = make_config("tiny", {"ac.controller": "tracker+pid"})


def _agent(cfg=CFG, seed=0):
    law = PIDLaw.make(build_pid(cfg).gains, 1, 2, cfg.env.p_limit_kpa, cfg.env.control_period_s)
    return Agent(cfg, training_trajectories(cfg, 0), seed=seed, pid=law)


def _episode(ctrl, seed=3, replay=None):
    env = make_env_for(CFG, seed=seed)
    traj = g.sine(60, 10.0, 15.0, 1.5, name="sine")
    return run_episode(TrackingEnv(env, CFG.task), ctrl, traj, seed=seed, replay=replay,
                       p_limit_kpa=CFG.env.p_limit_kpa if replay is not None else None)


def test_untrained_residual_controller_is_the_pid_bit_for_bit():
    pid_log = _episode(build_pid(CFG))
    res_log = _episode(PolicyController(_agent(), CFG.env.p_limit_kpa))
    assert np.array_equal(pid_log.command_kpa, res_log.command_kpa, equal_nan=True)
    assert np.array_equal(pid_log.angle_deg, res_log.angle_deg)


def test_exploring_residual_stays_within_its_bound_of_the_pid():
    agent = _agent()
    for v in flatten(agent.actor).values():                 # an actor far from zero
        v += np.random.default_rng(1).normal(scale=2.0, size=v.shape).astype(v.dtype)
    ctrl = PolicyController(agent, CFG.env.p_limit_kpa, explore=True)
    pid = build_pid(CFG)
    ctrl.reset(), pid.reset()
    env = TrackingEnv(make_env_for(CFG, seed=0), CFG.task)
    obs, info = env.reset(seed=0, options={"trajectory": g.sine(40, 10.0, 15.0, 1.5, name="s")})
    moved = 0.0
    for _ in range(39):
        base = pid.act(obs, info["tau"])
        cmd = ctrl.act(obs, info["tau"])
        assert np.all(np.abs(cmd - base) <= CFG.ac.residual_kpa + 1e-9)
        assert np.all((cmd >= 0) & (cmd <= CFG.env.p_limit_kpa))
        moved = max(moved, float(np.abs(cmd - base).max()))
        obs, _, _, _, info = env.step(cmd)
    assert moved > 0.2 * CFG.ac.residual_kpa                # and it does use its range


def test_replay_holds_the_command_sent_and_the_world_model_input_is_it():
    rows = []
    agent = _agent()
    for v in flatten(agent.actor).values():
        v += np.random.default_rng(2).normal(scale=1.0, size=v.shape).astype(v.dtype)
    ctrl = PolicyController(agent, CFG.env.p_limit_kpa, explore=True)
    log = _episode(ctrl, replay=type("R", (), {"add": lambda self, r: rows.append(r)})())
    sent = np.array([r["action"] for r in rows[1:]])          # a_{t-1} of row t
    np.testing.assert_array_equal(sent, kpa_to_action(log.command_kpa[:-1], CFG.env.p_limit_kpa))
    np.testing.assert_array_equal(ctrl.carry["a"][0], sent[-1])


def test_pid_states_along_a_replay_window_are_the_collectors():
    pid = build_pid(CFG)
    rows = []
    _episode(pid, replay=type("R", (), {"add": lambda self, r: rows.append(r)})())
    batch = {k: np.stack([r[k] for r in rows])[None] for k in ("obs", "tau", "is_first")}      # (1, T, ...)
    law = pid.law
    states, warm = pid_states_along(law, batch)
    assert not warm[:10].any() and warm[10:].all()             # a window's first row is_first says nothing
    pid.reset()
    for t, r in enumerate(rows[:-1]):
        for k in ("integral", "d_state", "prev_angle"):
            np.testing.assert_array_equal(states[k][t], pid.state[k][0])
        pid.act(r["obs"].astype(np.float64), r["tau"].astype(np.float64))
    two = {k: np.concatenate([v[:, -6:], v[:, :20]], axis=1) for k, v in batch.items()}   # an episode starts at t=6
    _, warm = pid_states_along(law, two)
    assert not warm[:6].any() and warm[6:].all()


def test_snapshot_carries_the_pid_it_was_trained_on(tmp_path):
    agent = _agent()
    agent.pid = PIDLaw.make(PIDGains(kp=1.25, ki=2.5), 1, 2, 200.0, 0.1)
    save_snapshot(agent, tmp_path / SNAPSHOT, 0, 0)
    pol, cfg = policy_from_run(tmp_path)
    assert pol.pid.gains == agent.pid.gains and np.array_equal(pol.pid.p_limit, [200.0, 200.0])
    assert cfg.ac.controller == "tracker+pid"
    assert build_controller("tracker+pid", CFG, run_dir=tmp_path).residual is not None
    with pytest.raises(ValueError, match="tracker\\+pid policy, not tracker"):
        build_controller("tracker", CFG, run_dir=tmp_path)


def test_a_run_keeps_a_copy_of_the_gains_it_learns_on(tmp_path):
    law = residual_base(CFG, tmp_path)
    assert (tmp_path / "pid_gains.json").is_file() and law.gains == build_pid(CFG).gains
    (tmp_path / "pid_gains.json").write_text('{"gains": {"kp": 9.0}}')
    assert residual_base(CFG, tmp_path).gains.kp == 9.0      # a resumed run keeps its own copy
    assert residual_base(make_config("tiny"), tmp_path) is None


def test_agent_refuses_a_mismatched_base():
    with pytest.raises(ValueError, match="needs the PID"):
        Agent(CFG, seed=0)
    with pytest.raises(ValueError, match="needs the PID"):
        Agent(make_config("tiny"), seed=0, pid=PIDLaw.make(PIDGains(), 1, 2, 300.0))
