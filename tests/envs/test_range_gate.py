"""The braking range-of-motion gate (envs/range_gate.py), alone and inside SafetyWrapper on the simulator.

p1 at 300 kPa reaches about -25 deg, 15 deg past the lower edge of its default safe range (-10..50 deg): the
hard trip is the last line of defence, and prefill-style exploration or a bad policy must never reach it."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from tracker_lite.config import EnvConfig, make_config
from tracker_lite.envs import make_env
from tracker_lite.envs.range_gate import PLANTS, GateParams, brake, for_preset
from tracker_lite.envs.safety import SafetyWrapper
from tracker_lite.envs.tracking import TrackingEnv
from tracker_lite.run.controllers import build_controller
from tracker_lite.run.driver import draw_episode, prefill_behaviour, run_episode, training_trajectories
from tracker_lite.task.suites import load_suite, suite_for

LIMIT = 300.0
P = GateParams()
PID_COST_MARGIN = 1.10       # the supervised tuned PID's suite MSE within 10 % of the bare simulator's
kpa = st.floats(0.0, LIMIT)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.floats(-20.0, 60.0), st.floats(-400.0, 400.0), kpa, kpa, kpa, kpa)
@example(33.9375, 168.0, 0.0, 0.0, 164.0, 0.0)     # braking at the top while the far edge's cap slows the vent
def test_gate_only_brakes(angle, vel, pf, pe, hf, he):
    q, changed = brake(angle, vel, [pf, pe], -10.0, 50.0, LIMIT, P, [hf, he])
    assert np.all(q >= 0.0) and np.all(q <= LIMIT)
    # it never adds to the drive toward the edge it guards: the flexor only falls near the top, the extensor only
    # near the bottom; an antagonist only rises
    assert changed == bool(np.any(q != [pf, pe]))
    if q[0] > pf:
        assert q[1] <= pe                      # the flexor rose: it is braking a fall toward the lower edge
    if q[1] > pe:
        assert q[0] <= pf


def test_gate_leaves_ordinary_commands_alone_and_brakes_at_the_edge():
    q, changed = brake(20.0, 0.0, [120.0, 80.0], -10.0, 50.0, LIMIT, P, [110.0, 80.0])
    assert not changed and list(q) == [120.0, 80.0]
    # past edge - margin the pusher may not rise; the brake grows with the predicted excess, full at ramp_deg
    q, changed = brake(48.0, 0.0, [250.0, 0.0], -10.0, 50.0, LIMIT, P, [200.0, 0.0])
    assert changed and q[0] <= 200.0 and q[1] > 0.0
    q, _ = brake(48.0, 300.0, [250.0, 0.0], -10.0, 50.0, LIMIT, P, [200.0, 0.0])
    assert q[0] == 0.0 and q[1] == pytest.approx(P.brake_fraction * LIMIT)
    # fast toward the lower edge: braked before it gets there (speed x lag)
    q, changed = brake(5.0, -200.0, [0.0, 250.0], -10.0, 50.0, LIMIT, P, [0.0, 250.0])
    assert changed and q[1] < 250.0 and q[0] > 0.0
    # the same speed away from the edge is not touched, nor is holding the measured pressures near an edge
    assert not brake(5.0, 200.0, [0.0, 250.0], -10.0, 50.0, LIMIT, P, [0.0, 250.0])[1]
    assert not brake(-6.0, 0.0, [3.0, 170.0], -10.0, 50.0, LIMIT, P, [3.0, 170.0])[1]


def test_near_an_edge_co_contraction_is_not_taken_as_torque_neutral():
    """Prefill drew flexor 45 / extensor 261 kPa at -6.5 deg holding 3 / 173: the raw difference allowed 216 kPa of
    extensor and the joint fell 3 deg; near the edge the flexor's rise is not credited, so the extensor stays put."""
    q, _ = brake(-6.5, 0.0, [44.8, 261.2], -10.0, 50.0, LIMIT, P, [3.1, 172.8])
    assert q[0] == pytest.approx(44.8) and q[1] <= 172.8 + 4.0
    # far from the edge the same co-contraction passes as the pressure difference (a controller's step from rest)
    q, changed = brake(24.5, 0.0, [49.5, 150.0], -10.0, 50.0, LIMIT, P, [0.7, 1.1])
    assert not changed


def test_the_plant_presets():
    assert for_preset("finger") == GateParams() == for_preset(None) == for_preset("unknown")
    assert for_preset("manip").lag_s < GateParams().lag_s      # the manipulator has stopped when it is measured
    for p in PLANTS.values():
        p.check()


def test_the_tuned_pid_loses_little_to_the_gate():
    """The shipped PID through SafetyWrapper against the bare simulator, the preset's whole suite (seed 0): the gate
    acts only where the joint could reach an edge (the gate once cost it 3.5 -> 164 deg^2 on manip)."""
    for preset in ("manip", "finger"):
        cfg = make_config(preset, {"env.participant": "p1"} if preset == "finger" else {})
        mses = []
        for supervised in (False, True):
            env = make_env(cfg.env, 0)
            env = SafetyWrapper(env, log=lambda m: None) if supervised else env
            tracking, ctrl = TrackingEnv(env, cfg.task), build_controller("pid", cfg, env=env)
            trajs = load_suite(suite_for(cfg), env.angle_range_deg, cfg.task.max_speed_dps)
            mses.append(np.mean([run_episode(tracking, ctrl, t, seed=i).mse for i, t in enumerate(trajs)]))
        assert mses[1] <= PID_COST_MARGIN * mses[0], (preset, mses)


def _run(cfg, safe, act, steps: int) -> tuple[int, float, float]:
    """Prefill-style: training targets, act(episode) -> controller, until `steps` steps; (hard trips, min, max
    true angle). A trip is acknowledged (an operator) and counted."""
    tracking = TrackingEnv(safe, cfg.task)
    trajs, rng = training_trajectories(cfg, 0), np.random.default_rng(5)
    trips, lo, hi, done, ep = 0, np.inf, -np.inf, 0, 0
    while done < steps:
        traj, seed = draw_episode(trajs, rng)
        log = run_episode(tracking, act(ep), traj, seed)
        done += log.steps_completed
        true = log.true_angle_deg[np.isfinite(log.true_angle_deg)]
        lo, hi = min(lo, float(true.min())), max(hi, float(true.max()))
        if log.stopped_by is not None:
            trips += 1
            safe.acknowledge()
        ep += 1
    return trips, lo, hi


@pytest.fixture
def wide():
    cfg = make_config("finger", {"env.participant": "p1", "env.p_limit_kpa": LIMIT})
    env = make_env(cfg.env, 0)
    safe = SafetyWrapper(env, log=lambda m: None)
    reach = env.reachable_range_deg(LIMIT)
    lo, hi = safe.safe_range_deg
    assert lo - reach[0] >= 10.0, (reach, (lo, hi))        # the passive reach exceeds the safe range by >= 10 deg
    return cfg, safe


def test_prefill_exploration_never_reaches_the_hard_range(wide):
    cfg, safe = wide
    rng = np.random.default_rng(0)
    trips, lo, hi = _run(cfg, safe, lambda ep: prefill_behaviour(cfg, safe, ep, rng), 20_000)
    assert trips == 0 and lo > safe.lo and hi < safe.hi, (trips, lo, hi)
    assert safe.counters["rom_gated"] > 0 and safe.counters["safe_states"] == 0
    assert lo < 0.0                                          # it still explores below the task range


class BadPolicy:
    """Full pressure toward whichever edge is nearer, flipping to the other edge now and then (bang-bang)."""

    def __init__(self, rng):
        self.rng = rng

    def reset(self):
        pass

    def act(self, obs, tau):
        down = obs[0] < 20.0 if self.rng.random() > 0.05 else obs[0] >= 20.0
        return np.array([0.0, LIMIT]) if down else np.array([LIMIT, 0.0])


def test_a_bad_policy_never_reaches_the_hard_range(wide):
    cfg, safe = wide
    rng = np.random.default_rng(1)
    trips, lo, hi = _run(cfg, safe, lambda ep: BadPolicy(rng), 20_000)
    assert trips == 0 and lo > safe.lo and hi < safe.hi, (trips, lo, hi)
    assert safe.counters["rom_gated"] > 1000


def test_the_hard_trip_still_latches_without_the_gate():
    """With the gate opened wide the same bad policy trips the hard range, and nothing re-arms by itself."""
    env = make_env(EnvConfig(preset="finger", participant="p1", p_limit_kpa=LIMIT), 0)
    safe = SafetyWrapper(env, log=lambda m: None)
    safe.gate = GateParams(margin_deg=0.0, lag_s=0.0, decel_dps2=1e12, ramp_deg=1e-6, kpa_per_deg=1e6)
    safe.reset()
    for _ in range(50):
        *_, truncated, info = safe.step(np.array([0.0, LIMIT]))
        if truncated:
            break
    assert truncated and info["safe_state"] == "angle_out_of_range"
    with pytest.raises(Exception, match="safe state"):
        safe.step(np.array([0.0, 0.0]))
