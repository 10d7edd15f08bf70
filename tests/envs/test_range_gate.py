"""The braking range-of-motion gate (envs/range_gate.py), alone and inside SafetyWrapper on the simulator.

p1 at 300 kPa reaches about -25 deg, 15 deg past the lower edge of its default safe range (-10..50 deg): the
hard trip is the last line of defence, and prefill-style exploration or a bad policy must never reach it."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker_lite.config import EnvConfig, make_config
from tracker_lite.envs import make_env
from tracker_lite.envs.range_gate import GateParams, brake
from tracker_lite.envs.safety import SafetyWrapper
from tracker_lite.envs.tracking import TrackingEnv
from tracker_lite.run.driver import draw_episode, prefill_behaviour, run_episode, training_trajectories

LIMIT = 300.0
P = GateParams()
kpa = st.floats(0.0, LIMIT)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.floats(-20.0, 60.0), st.floats(-400.0, 400.0), kpa, kpa, kpa, kpa)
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
    q, _ = brake(48.0, 0.0, [250.0, 0.0], -10.0, 50.0, LIMIT, P, [200.0, 0.0])      # past edge - margin
    assert q[0] == 0.0 and q[1] >= P.brake_fraction * LIMIT - 1e-9
    # fast toward the lower edge from the middle: braked before it gets there (speed x lag)
    q, changed = brake(15.0, -150.0, [0.0, 250.0], -10.0, 50.0, LIMIT, P, [0.0, 250.0])
    assert changed and q[1] < 250.0 and q[0] > 0.0
    # the same speed away from the edge is not touched
    assert not brake(15.0, 150.0, [0.0, 250.0], -10.0, 50.0, LIMIT, P, [0.0, 250.0])[1]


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
