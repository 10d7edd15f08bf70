"""Actor-critic in imagination: lambda-returns, index alignment and the dynamics gradient."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from tracker_lite.config import make_config, with_overrides
from tracker_lite.model import actor_critic as AC
from tracker_lite.model import world_model as WM
from tracker_lite.nn.gradcheck import numerical_grad, rel_error
from tracker_lite.nn.tree import flatten, tree_astype
from tracker_lite.task.reward import reward as task_reward


def test_lambda_return_hand_computed():
    # H = 2, gamma = 0.5, lambda = 0.5: R_2 = v_2 = 4; R_1 = r_2 + 0.5 (0.5 v_2 + 0.5 R_2) = 1 + 2 = 3;
    # R_0 = r_1 + 0.5 (0.5 v_1 + 0.5 R_1) = 2 + 0.5 (1 + 1.5) = 3.25
    r = np.array([[2.0, 1.0]])          # r_1, r_2
    v = np.array([[9.0, 2.0, 4.0]])     # v_0 (unused by R), v_1, v_2
    R = AC.lambda_returns(r, v, 0.5, 0.5)
    np.testing.assert_allclose(R, [[3.25, 3.0]])


def test_lambda_return_backward_matches_finite_differences():
    rng = np.random.default_rng(0)
    r, v, w = rng.normal(size=(3, 5)), rng.normal(size=(3, 6)), rng.normal(size=(3, 5))
    dr, dv = AC.lambda_returns_backward(w, 0.9, 0.7)
    f = lambda: float((w * AC.lambda_returns(r, v, 0.9, 0.7)).sum())
    assert rel_error(dr, numerical_grad(f, r)) < 1e-8
    assert rel_error(dv, numerical_grad(f, v)) < 1e-8


def tiny(entropy=1e-2, horizon=3, fitting=False, gain=False, reward_source="head", controller="tracker", lookahead=1):
    cfg = make_config("default", {"model.deter": 4, "model.stoch_groups": 2, "model.stoch_classes": 3,
                                  "model.hidden": 4, "model.layers": 1, "task.lookahead": lookahead,
                                  "ac.hidden": 5, "ac.layers": 1, "ac.horizon": horizon, "ac.entropy": entropy,
                                  "finetune.fitting_input": fitting, "finetune.fitting_gain": gain,
                                  "ac.reward_source": reward_source, "ac.controller": controller})
    d = WM.Dims.from_config(cfg)
    rng = np.random.default_rng(3)
    wm = tree_astype(WM.init_params(rng, d), np.float64)
    for v in flatten(wm).values():
        v += rng.normal(scale=0.3, size=v.shape)
    actor = tree_astype(AC.init_actor(rng, d, cfg), np.float64)
    if controller == "tracker+pid":                                  # a trained residual, not the zero one
        for v in flatten(actor).values():
            v += rng.normal(scale=0.5, size=v.shape)
    critic = tree_astype(AC.init_critic(rng, d, cfg), np.float64)
    for v in flatten(critic).values():
        v += rng.normal(scale=0.3, size=v.shape)
    N, H = 3, cfg.ac.horizon
    inputs = dict(h0=rng.normal(size=(N, d.deter)), z0=np.eye(3)[rng.integers(0, 3, (N, 2))].reshape(N, 6),
                  taus=rng.normal(size=(N, H + 1, d.tau)), noise=rng.uniform(0.05, 0.95, size=(N, H, d.act)),
                  uniform=rng.random((N, H, d.groups)))
    if fitting:
        inputs["fitting"] = np.array([[0.0], [1.0], [1.0]])               # (N, 1) the start states' fittings
    return cfg, d, wm, actor, critic, inputs


class FrozenActorInput:
    """The actor sees sg(s_k): freeze its inputs at the recorded forward, as the ST samples."""

    def __init__(self, actor, orig):
        self.actor, self.orig, self.inputs, self.replay, self.i = actor, orig, [], False, 0

    def __call__(self, p, x):
        if p is self.actor:
            if self.replay:
                x = self.inputs[self.i]
                self.i += 1
            else:
                self.inputs.append(x.copy())
        return self.orig(p, x)


@pytest.mark.parametrize("entropy,fitting,gain,source", [(0.0, False, False, "head"), (0.05, False, False, "head"),
                                                         (0.05, True, False, "head"), (0.05, True, True, "head"),
                                                         (0.0, False, False, "decoded"), (0.05, True, True, "decoded")])
def test_actor_gradient_through_imagination_matches_finite_differences(frozen_st, monkeypatch, entropy, fitting, gain,
                                                                       source):
    cfg, d, wm, actor, critic, x = tiny(entropy, fitting=fitting, gain=gain, reward_source=source)
    check_actor_gradient(frozen_st, monkeypatch, cfg, d, wm, actor, critic, x)


def check_actor_gradient(frozen_st, monkeypatch, cfg, d, wm, actor, critic, x, constant_values=False):
    """actor_backward against central differences of actor_loss, the ST samples and the actor's inputs frozen
    (and the values, where the actor sees them as constants); returns the imagined rollout."""
    frozen_in = FrozenActorInput(actor, AC.mlp_forward)
    frozen_v = FrozenValues(critic, frozen_in) if constant_values else frozen_in
    monkeypatch.setattr(AC, "mlp_forward", frozen_v)
    img, cache = AC.imagine_forward(wm, d, actor, critic, cfg, **x)
    grads = AC.actor_backward(wm, d, actor, critic, cfg, img, cache)
    frozen_st.start_replay()
    frozen_in.replay = frozen_v.replay = True

    def f():
        frozen_st.rewind()
        frozen_in.i = 0
        return AC.actor_loss(AC.imagine_forward(wm, d, actor, critic, cfg, **x)[0], cfg)

    for key, val in flatten(actor).items():
        err = rel_error(flatten(grads)[key], numerical_grad(f, val))
        assert err < 1e-6, f"actor {key}: relative error {err:.3g}"
    return img


def test_actor_gradient_is_nonzero_without_entropy():
    """DreamerV2 ports often lose the dynamics gradient silently; with eta = 0 it must remain."""
    cfg, d, wm, actor, critic, x = tiny(entropy=0.0)
    img, cache = AC.imagine_forward(wm, d, actor, critic, cfg, **x)
    grads = AC.actor_backward(wm, d, actor, critic, cfg, img, cache)
    norm = np.sqrt(sum(float((g ** 2).sum()) for g in flatten(grads).values()))
    assert norm > 1e-6


def test_imagination_aligns_reward_with_tau_k():
    """r_{k+1} is predicted from (s_{k+1}, tau_k): perturbing tau_H changes values only, not rewards."""
    cfg, d, wm, actor, critic, x = tiny()
    img, _ = AC.imagine_forward(wm, d, actor, critic, cfg, **x)
    taus = x["taus"].copy()
    taus[:, -1] += 5.0
    img2, _ = AC.imagine_forward(wm, d, actor, critic, cfg, **dict(x, taus=taus))
    np.testing.assert_array_equal(img.rewards, img2.rewards)
    assert not np.allclose(img.values[:, -1], img2.values[:, -1])
    taus = x["taus"].copy()
    taus[:, 0] += 5.0                      # tau_0 drives a_0 and the reward r_1
    img3, _ = AC.imagine_forward(wm, d, actor, critic, cfg, **dict(x, taus=taus))
    assert not np.allclose(img.rewards[:, 0], img3.rewards[:, 0])


def test_critic_gradient_matches_finite_differences():
    cfg, d, wm, actor, critic, x = tiny()
    img, _ = AC.imagine_forward(wm, d, actor, critic, cfg, **x)
    loss, grads = AC.critic_loss_and_grads(critic, img)
    f = lambda: AC.critic_loss_and_grads(critic, img)[0]
    for key, val in flatten(critic).items():
        assert rel_error(flatten(grads)[key], numerical_grad(f, val)) < 1e-7, key


def test_decoded_reward_is_the_paper_reward_of_the_decoded_observation():
    """r_{k+1} of ac.reward_source=decoded: task/reward.py's formula on dec(s_{k+1}) de-normalised, against tau_k."""
    cfg, d, wm, actor, critic, x = tiny(reward_source="decoded")
    img, _ = AC.imagine_forward(wm, d, actor, critic, cfg, **x)
    o = WM.mlp_forward(wm["dec"], img.feats[:, 1:])[0]                    # (N, H, 4): angle, velocity, 2 pressures
    t = cfg.task
    want = task_reward(o[..., :1] * t.angle_scale_deg, x["taus"][:, :-1, :1] * t.angle_scale_deg,
                       o[..., 1:2] * t.velocity_scale_dps, x["taus"][:, :-1, 1:2] * t.velocity_scale_dps,
                       o[..., 2:] * cfg.env.p_limit_kpa, t)
    np.testing.assert_allclose(img.rewards, want, rtol=1e-12)


def test_decoded_reward_backward_matches_finite_differences():
    """dL/dfeat of the decoded reward, the wrong-way indicator held (its derivative is 0 almost everywhere)."""
    cfg, d, wm, actor, critic, x = tiny(reward_source="decoded")
    rng = np.random.default_rng(5)
    feat, tau, w = rng.normal(size=(3, 2, d.feat)), rng.normal(size=(3, 2, d.tau)), rng.normal(size=(3, 2))
    cfg = with_overrides(cfg, {"task.gamma": 3000.0})                    # an effort term larger than the paper's, to test it
    r, cache = WM.decoded_reward_forward(wm, d, cfg, feat, tau)
    dfeat = WM.decoded_reward_backward(wm, cache, w)
    f = lambda: float((w * WM.decoded_reward_forward(wm, d, cfg, feat, tau)[0]).sum())
    assert rel_error(dfeat, numerical_grad(f, feat)) < 1e-7


class FrozenValues:
    """The slow critic's values held at the recorded forward (the residual's actor sees them as constants)."""

    def __init__(self, critic, inner):
        self.critic, self.inner, self.out, self.replay = critic, inner, None, False

    def __call__(self, p, x):
        if p is self.critic:
            if self.replay:
                return self.out
            self.out = self.inner(p, x)
            return self.out
        return self.inner(p, x)


def pid_base(cfg, N, law=None, seed=4):
    """The residual controller's base for `tiny`: a tuned-looking PID with a warm, random start state."""
    from tracker_lite.control.pid import PIDGains, PIDLaw
    law = law or PIDLaw.make(PIDGains(kp=4.0, ki=30.0, kd=0.3, kff=2.0, ff_center_deg=10.0, floor_kpa=40.0), 1, 2,
                             cfg.env.p_limit_kpa, 0.1)
    rng = np.random.default_rng(seed)
    state0 = {"integral": rng.normal(scale=0.5, size=(N, 1)), "d_state": rng.normal(size=(N, 1)),
              "prev_angle": rng.normal(scale=20.0, size=(N, 1)), "has_prev": np.ones((N, 1), bool)}
    return AC.PIDBase(pid=law, state0=state0, residual_kpa=75.0, p_scale=cfg.env.p_limit_kpa,
                      envelope=np.full(WM.Dims.from_config(cfg).tau, 1.5, np.float32))   # some windows gated


@pytest.mark.parametrize("entropy,horizon,lookahead", [(0.0, 3, 1), (0.05, 4, 3)])
def test_residual_actor_gradient_through_the_pid_matches_finite_differences(frozen_st, monkeypatch, entropy, horizon,
                                                                            lookahead):
    """The residual's dynamics gradient: through x_k, and through the PID on every decoded s_k and its carried state."""
    cfg, d, wm, actor, critic, x = tiny(entropy, horizon=horizon, reward_source="decoded", controller="tracker+pid",
                                        lookahead=lookahead)
    x["base"] = pid_base(cfg, x["h0"].shape[0])
    img = check_actor_gradient(frozen_st, monkeypatch, cfg, d, wm, actor, critic, x, constant_values=True)
    assert np.abs(img.residuals).max() > 1.0                        # the residual moves the command


def test_residual_gradient_needs_the_pid_path(frozen_st, monkeypatch):
    """Cutting the PID's input gradient changes the actor's gradient: the check above sees that path."""
    cfg, d, wm, actor, critic, x = tiny(0.0, horizon=4, reward_source="decoded", controller="tracker+pid")
    x["base"] = pid_base(cfg, x["h0"].shape[0])
    img, cache = AC.imagine_forward(wm, d, actor, critic, cfg, **x)
    full = flatten(AC.actor_backward(wm, d, actor, critic, cfg, img, cache))
    law = x["base"].pid

    class NoInputGradient:                                           # the PID with its input gradient cut
        def __getattr__(self, name):
            return getattr(law, name)

        def effort_step_backward(self, c, du, ds, od):
            return np.zeros((du.shape[0], od)), None

    cut = dataclasses.replace(x["base"], pid=NoInputGradient())
    img, cache = AC.imagine_forward(wm, d, actor, critic, cfg, **dict(x, base=cut))
    part = flatten(AC.actor_backward(wm, d, actor, critic, cfg, img, cache))
    assert max(rel_error(full[k], part[k]) for k in full) > 1e-3


def test_untrained_residual_actor_has_mean_exactly_zero():
    cfg = with_overrides(tiny()[0], {"ac.controller": "tracker+pid", "ac.reward_source": "decoded"})
    d = WM.Dims.from_config(cfg)
    actor = AC.init_actor(np.random.default_rng(0), d, cfg)
    rng = np.random.default_rng(1)
    feat, tau = rng.normal(size=(7, d.feat)).astype(np.float32), rng.normal(size=(7, d.tau)).astype(np.float32)
    from tracker_lite.nn import distributions as D
    assert np.all(D.actor_mean(AC.actor_forward(actor, cfg, 1, feat, tau, np.ones(d.tau, np.float32))[0]) == 0.0)
    assert np.abs(actor["out"]["w"][:, d.act:]).sum() > 0          # the spread is learnt as before


def test_feedforward_features_are_the_targets_motion():
    """Angles relative to the window's first target, velocities as they are; layout [a1 v1 a2 v2 ...] per joint."""
    tau = np.array([[10.0, 20.0, 1.0, 2.0, 13.0, 18.0, 3.0, 4.0, 11.0, 30.0, 5.0, 6.0]])   # l = 3, n = 2
    phi = AC.feedforward_features(tau, 2)
    np.testing.assert_array_equal(phi, [[0.0, 0.0, 1.0, 2.0, 3.0, -2.0, 3.0, 4.0, 1.0, 10.0, 5.0, 6.0]])
    np.testing.assert_array_equal(tau[0, :2], [10.0, 20.0])        # the input is not changed


def test_trained_residual_is_exactly_zero_where_the_target_holds_still():
    """Whatever the weights and the state, a still target gets no residual: the controller is the PID there;
    a moving one gets one, and it does not depend on the model state."""
    cfg, d, wm, actor, critic, x = tiny(reward_source="decoded", controller="tracker+pid", lookahead=4)
    from tracker_lite.nn import distributions as D
    rng = np.random.default_rng(5)
    feat = rng.normal(size=(6, d.feat))
    big = np.full(d.tau, 100.0)                                      # every window inside the envelope
    still = np.tile(np.array([0.3, 0.0] * 4), (6, 1)) * np.arange(1, 7)[:, None]   # (6, tau): six held angles
    assert np.all(D.actor_mean(AC.actor_forward(actor, cfg, 1, feat, still, big)[0]) == 0.0)
    moving = rng.normal(size=(6, d.tau))
    mean = D.actor_mean(AC.actor_forward(actor, cfg, 1, feat, moving, big)[0])
    assert np.abs(mean).min() > 1e-6
    np.testing.assert_array_equal(mean, D.actor_mean(AC.actor_forward(actor, cfg, 1, feat[::-1], moving, big)[0]))


def test_residual_actor_gradient_ignores_the_critics_state_gradient():
    """Scaling the critic's weights changes the values (constants for the actor), not the residual's gradient."""
    cfg, d, wm, actor, critic, x = tiny(0.0, horizon=4, reward_source="decoded", controller="tracker+pid")
    x["base"] = pid_base(cfg, x["h0"].shape[0])
    img, cache = AC.imagine_forward(wm, d, actor, critic, cfg, **x)
    g1 = flatten(AC.actor_backward(wm, d, actor, critic, cfg, img, cache))
    other = tree_astype(critic, np.float64)
    for v in flatten(other).values():
        v *= 3.0
    img, cache = AC.imagine_forward(wm, d, actor, other, cfg, **x)
    g2 = flatten(AC.actor_backward(wm, d, actor, other, cfg, img, cache))
    assert max(rel_error(g1[k], g2[k]) for k in g1) < 1e-12


def test_residual_is_gated_to_the_envelope_of_its_training_targets():
    """Full inside the envelope, fading linearly to 0 at 1.5 times it on any entry; zero beyond, never growing."""
    cfg, d, wm, actor, critic, x = tiny(reward_source="decoded", controller="tracker+pid", lookahead=2)
    from tracker_lite.nn import distributions as D
    env = np.array([1e-6, 2.0, 1.0, 2.0], np.float32)               # [a1 v1 a2 v2]: a1's entry is always 0
    base = np.array([[5.0, 1.0, 5.5, 1.0]])                          # phi = [0, 1, 0.5, 1]: inside
    feat = np.zeros((1, d.feat))
    mean = lambda tau, e: D.actor_mean(AC.actor_forward(actor, cfg, 1, feat, tau, e)[0])
    full = mean(base, env)
    np.testing.assert_array_equal(full, mean(base, env * 10))       # inside: the gate is 1
    assert np.abs(full).min() > 1e-6
    np.testing.assert_array_equal(mean(base, env / 2.0), full)      # s = 1: the edge, still full
    np.testing.assert_array_equal(mean(base, env / 3.01), 0.0)      # s just past 1.5 times the envelope: gone
    np.testing.assert_array_equal(mean(base, env / 4.0), 0.0)       # and beyond
    half = mean(base, env / 2.5)                                     # s = 1.25: the mean's raw halved
    assert np.all(np.abs(half) < np.abs(full)) and np.all(np.abs(half) > 0)
    raw = AC.actor_forward(actor, cfg, 1, feat, base, env)[0]
    np.testing.assert_allclose(AC.actor_forward(actor, cfg, 1, feat, base, env / 2.5)[0][:, :d.act], 0.5 * raw[:, :d.act])
    e = AC.ff_envelope(np.array([[[5.0, 1.0, 4.0, -3.0]], [[2.0, 0.5, 2.5, 0.0]]]), 1)
    np.testing.assert_array_equal(e, np.array([1e-6, 1.0, 1.0, 3.0], np.float32))
