"""The PID step's backward pass against central differences, through a rollout that carries its state.

The residual controller's imagination differentiates the PID along the imagined trajectory
(integral, derivative filter and previous angle carried from step to step), so the check runs
over several steps, with limits tight enough that the anti-windup and output clamps all act.
"""
import numpy as np
import pytest

from tracker_lite.control.pid import PIDController, PIDGains, PIDLaw, STATE_KEYS, pid_backward, pid_forward

B, T = 6, 12


def rollout(law, angles, targets, vels=None):
    """sum_t w_t . p_t over T steps from the reset state; angles, targets, target velocities (B, T, n); also the
    caches."""
    w = np.random.default_rng(5).normal(size=(T, B, law.m))
    vels = np.zeros_like(targets) if vels is None else vels
    state, caches, loss = law.init_state(B), [], 0.0
    for t in range(T):
        obs = np.concatenate([angles[:, t], np.zeros((B, law.n + law.m))], axis=-1)
        tau = np.concatenate([targets[:, t], vels[:, t]] * 3, axis=-1)
        p, state, c = pid_forward(law, state, obs, tau)
        caches.append(c)
        loss += float(np.sum(w[t] * p))
    return loss, caches, w


def analytic(law, angles, targets, vels=None):
    _, caches, w = rollout(law, angles, targets, vels)
    dangles = np.zeros_like(angles)
    dstate = None
    for t in range(T - 1, -1, -1):
        dobs, dstate = pid_backward(law, caches[t], w[t], dstate)
        dangles[:, t] = dobs[:, :law.n]
    return dangles, caches


@pytest.mark.parametrize("ki, kv", [(0.0, 0.0), (30.0, 0.0), (30.0, 0.8)])
def test_pid_backward_matches_central_differences(ki, kv):
    """With the velocity feedforward (kv) on a moving target: the term is data, but it moves the clamps."""
    law = PIDLaw.make(PIDGains(kp=4.0, ki=ki, kd=0.3, kff=2.0, kv=kv, ff_center_deg=20.0, floor_kpa=30.0,
                               d_filter=0.4), 1, 2, np.array([140.0, 110.0]), 0.1)
    rng = np.random.default_rng(3)
    angles = rng.uniform(0.0, 40.0, size=(B, T, 1))
    targets = rng.uniform(0.0, 40.0, size=(B, T, 1))
    vels = rng.uniform(-60.0, 60.0, size=(B, T, 1)) if kv else None
    dangles, caches = analytic(law, angles, targets, vels)
    num = np.zeros_like(angles)
    eps = 1e-6
    for idx in np.ndindex(angles.shape):
        a = angles.copy(); a[idx] += eps
        lp = rollout(law, a, targets, vels)[0]
        a[idx] -= 2 * eps
        lm = rollout(law, a, targets, vels)[0]
        num[idx] = (lp - lm) / (2 * eps)
    np.testing.assert_allclose(dangles, num, rtol=1e-5, atol=1e-6)
    srcs = np.concatenate([c[0][1].ravel() for c in caches])
    if ki > 0:                                         # every branch of the anti-windup was taken and checked
        assert set(np.unique(srcs)) >= {0, 1, 2}, np.unique(srcs)
    assert any(not c[0][2].all() for c in caches)     # the output clamp held somewhere (no gradient there)
    assert np.abs(dangles).sum() > 0


def test_velocity_feedforward_adds_kv_times_the_target_velocity():
    """One step, no feedback: the effort is kff (target - centre) + kv omega_target, split over the pair."""
    law = PIDLaw.make(PIDGains(kp=0.0, ki=0.0, kd=0.0, kff=2.0, kv=0.5, ff_center_deg=20.0, floor_kpa=10.0),
                      1, 2, 300.0)
    tau = np.array([[25.0, 30.0, 26.0, 30.0, 27.0, 30.0], [25.0, -40.0, 24.0, -40.0, 23.0, -40.0]])
    p, _, _ = pid_forward(law, law.init_state(2), np.array([[25.0, 0, 0, 0]] * 2), tau)
    assert np.allclose(p[0], [10.0 + 10.0 + 15.0, 10.0]) and np.allclose(p[1], [10.0, 10.0 + 20.0 - 10.0])


def test_state_gradient_keys_match_state():
    law = PIDLaw.make(PIDGains(), 1, 2, 300.0)
    s = law.init_state(2)
    _, s1, c = pid_forward(law, s, np.zeros((2, 4)), np.ones((2, 6)))
    _, ds = pid_backward(law, c, np.ones((2, 2)), None)
    assert set(ds) == set(STATE_KEYS) and all(ds[k].shape == s1[k].shape for k in STATE_KEYS)


def test_controller_is_the_batched_step_with_a_batch_of_one():
    g = PIDGains(kp=3.0, ki=20.0, kd=0.2, kff=1.5, ff_center_deg=10.0, floor_kpa=25.0)
    pid = PIDController(g, 1, 2, 200.0)
    law = PIDLaw.make(g, 1, 2, 200.0)
    state = law.init_state(3)
    rng = np.random.default_rng(0)
    for _ in range(30):
        obs = np.concatenate([rng.uniform(0, 40, (3, 1)), np.zeros((3, 3))], axis=-1)
        tau = np.repeat(rng.uniform(0, 40, (3, 2)), 3, axis=-1)
        p, state, _ = pid_forward(law, state, obs, tau)
        assert np.array_equal(pid.act(obs[1], tau[1]), p[1])
