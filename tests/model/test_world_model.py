"""World model: finite-difference check of the whole loss, shapes, index convention."""
from __future__ import annotations

import numpy as np
import pytest

from tracker_lite.config import make_config
from tracker_lite.model import world_model as WM
from tracker_lite.model.fitting import fitting_input
from tracker_lite.nn.gradcheck import numerical_grad, rel_error
from tracker_lite.nn.tree import flatten, tree_astype


def tiny_cfg(**over):
    base = {"model.deter": 5, "model.stoch_groups": 2, "model.stoch_classes": 3, "model.hidden": 4,
            "model.layers": 1, "model.free_nats": 0.0, "task.lookahead": 2, "model.reward_loss_scale": 3.0, "model.decoder_loss_scale": 2.0}
    base.update(over)
    return make_config("default", base)


def tiny_batch(rng, d, B=2, T=4):
    return {
        "obs": rng.normal(size=(B, T, d.obs)),
        "action": rng.uniform(-1, 1, size=(B, T, d.act)),
        "is_first": np.array([[True, False, False, False], [True, False, True, False]])[:B, :T],
        "reward": rng.normal(size=(B, T)) * 0.1,
        "tau_prev": rng.normal(size=(B, T, d.tau)),
    }


@pytest.mark.parametrize("free_nats,fitting,gain", [(0.0, False, False), (100.0, False, False), (0.0, True, False),
                                                    (0.0, True, True)])
def test_world_model_loss_gradient_matches_finite_differences(frozen_st, free_nats, fitting, gain):
    cfg = tiny_cfg(**{"model.free_nats": free_nats, "finetune.fitting_input": fitting, "finetune.fitting_gain": gain})
    d = WM.Dims.from_config(cfg)
    assert d.fitting == fitting and d.gated_action == gain and d.n_in == d.stoch + d.act * (2 if gain else 1) + fitting
    rng = np.random.default_rng(0)
    p = tree_astype(WM.init_params(rng, d), np.float64)
    for v in flatten(p).values():                      # non-zero biases and gains, so every path is exercised
        v += rng.normal(scale=0.3, size=v.shape)
    batch = tiny_batch(rng, d)
    if fitting:                                        # one sequence of each fitting: (B, 1)
        batch["fitting"] = fitting_input(d, np.array([False, True]), 2).astype(np.float64)
    uniform = rng.random((2, 4, d.groups))
    loss, _, cache = WM.loss_forward(p, d, cfg, batch, uniform)
    grads = WM.loss_backward(p, d, cfg, cache)
    frozen_st.start_replay()

    def f():
        frozen_st.rewind()
        return WM.loss_forward(p, d, cfg, batch, uniform)[0]

    assert abs(f() - loss) < 1e-12                     # replay reproduces the recorded forward
    flat_p, flat_g = flatten(p), flatten(grads)
    checked = set()
    for key in flat_p:
        sub = key.split("/")[0]
        errs = rel_error(flat_g[key], numerical_grad(f, flat_p[key]))
        assert errs < 1e-6, f"{key}: relative error {errs:.3g}"
        checked.add(sub)
    assert checked == {"enc", "img_in", "gru", "prior", "post", "dec", "rew"}
    if fitting:                                        # the fitting input's rows of W_in are trained
        assert np.abs(grads["img_in"]["w"][d.stoch + d.act:]).max(axis=1).min() > 1e-6


def test_the_fitting_input_changes_only_the_sequences_it_marks():
    """c enters the transition: with c's weights at zero both fittings' sequences are modelled alike; with
    weights, a sequence with c = 1 filters to other states, and c is checked against the model's dims."""
    cfg = tiny_cfg(**{"finetune.fitting_input": True})
    d = WM.Dims.from_config(cfg)
    rng = np.random.default_rng(1)
    p = WM.init_params(rng, d)
    batch = {k: np.asarray(v, np.float32) for k, v in tiny_batch(rng, d).items()}
    batch["is_first"] = batch["is_first"].astype(bool)
    batch["obs"][1], batch["action"][1], batch["is_first"][1] = batch["obs"][0], batch["action"][0], batch["is_first"][0]
    u = np.repeat(rng.random((1, 4, d.groups)).astype(np.float32), 2, axis=0)   # the same draws for both rows
    c = fitting_input(d, np.array([False, True]), 2)                               # (2, 1)
    p["img_in"]["w"][d.stoch + d.act] = 0.0
    hs = WM.observe_forward(p, d, batch["obs"], batch["action"], batch["is_first"], u, fitting=c)[0]
    np.testing.assert_allclose(hs[0], hs[1], atol=1e-6)
    p["img_in"]["w"][d.stoch + d.act] = 0.5
    hs = WM.observe_forward(p, d, batch["obs"], batch["action"], batch["is_first"], u, fitting=c)[0]
    assert np.abs(hs[0] - hs[1]).min() > 0
    with pytest.raises(ValueError, match="fitting_input"):
        WM.observe_forward(p, d, batch["obs"], batch["action"], batch["is_first"], u)
    gated = WM.Dims.from_config(tiny_cfg(**{"finetune.fitting_input": True, "finetune.fitting_gain": True}))
    pg = WM.init_params(rng, gated)                                               # c * a: one more row per muscle
    pg["img_in"]["w"][gated.stoch + gated.act:] = 0.0
    hs = WM.observe_forward(pg, gated, batch["obs"], batch["action"], batch["is_first"], u, fitting=c)[0]
    np.testing.assert_allclose(hs[0], hs[1], atol=1e-6)
    pg["img_in"]["w"][-gated.act:] = 0.5                                          # the gated action's rows alone
    hs = WM.observe_forward(pg, gated, batch["obs"], batch["action"], batch["is_first"], u, fitting=c)[0]
    assert np.abs(hs[0] - hs[1]).max() > 1e-3
    with pytest.raises(ValueError, match="fitting_gain"):
        tiny_cfg(**{"finetune.fitting_gain": True})
    np.testing.assert_array_equal(fitting_input(d, np.array([True, False, True]), 3), [[1.0], [0.0], [1.0]])
    assert fitting_input(d, None, 2).tolist() == [[1.0], [1.0]] and fitting_input(WM.Dims.from_config(tiny_cfg()), None, 2) is None


def test_wrong_backward_is_caught(frozen_st, monkeypatch):
    """The check above can fail: a reset that does not cut the gradient is detected."""
    cfg = tiny_cfg()
    d = WM.Dims.from_config(cfg)
    rng = np.random.default_rng(1)
    p = tree_astype(WM.init_params(rng, d), np.float64)
    batch = tiny_batch(rng, d)
    uniform = rng.random((2, 4, d.groups))
    _, _, cache = WM.loss_forward(p, d, cfg, batch, uniform)
    c_obs = cache[0]
    steps = c_obs[2]
    broken = [(None, *rest) for keep, *rest in steps]                 # forget the resets in backward
    cache = (( c_obs[0], c_obs[1], broken, c_obs[3]), *cache[1:])
    grads = WM.loss_backward(p, d, cfg, cache)
    frozen_st.start_replay()

    def f():
        frozen_st.rewind()
        return WM.loss_forward(p, d, cfg, batch, uniform)[0]

    w = flatten(p)["gru/dense/w"]
    assert rel_error(flatten(grads)["gru/dense/w"], numerical_grad(f, w)) > 1e-4


def test_shapes_are_checked_on_entry():
    cfg = tiny_cfg()
    d = WM.Dims.from_config(cfg)
    rng = np.random.default_rng(0)
    p = WM.init_params(rng, d)
    batch = {k: v.astype(np.float32) if v.dtype != bool else v for k, v in tiny_batch(rng, d).items()}
    batch["tau_prev"] = batch["tau_prev"][..., :-1]
    with pytest.raises(ValueError, match="tau_prev"):
        WM.loss_forward(p, d, cfg, batch, rng.random((2, 4, d.groups)).astype(np.float32))


def test_reward_head_sees_tau_prev_not_tau():
    """Index convention: the reward at t is predicted from (h_t, z_t, tau_{t-1}).

    Hand-built example: target angles 10, 20, 30, 40 at steps 0..3 and l = 2. Then
    tau_prev[1] (= tau_0) holds the targets of steps 1, 2 and tau[1] those of steps 2, 3; only
    tau_prev reaches the reward head, so changing tau leaves the loss unchanged.
    """
    from tracker_lite.task.tau import tau_windows
    from tracker_lite.task.trajectory import from_angles

    traj = from_angles("hand", np.array([10.0, 20.0, 30.0, 40.0]))
    tau = tau_windows(traj, 2)                          # (4, 4): [a(t+1), v(t+1), a(t+2), v(t+2)]
    assert tau[0, 0] == 20.0 and tau[0, 2] == 30.0 and tau[1, 0] == 30.0
    cfg = tiny_cfg()
    d = WM.Dims.from_config(cfg)
    rng = np.random.default_rng(0)
    p = WM.init_params(rng, d)
    raw = {"obs": rng.normal(size=(1, 3, d.obs)), "action": np.zeros((1, 3, d.act)),
           "is_first": np.array([[True, False, False]]), "reward": np.zeros((1, 3)),
           "tau_prev": tau[None, :3] * 0 + tau[None, [0, 0, 1]], "tau": tau[None, 1:4], "target": None}
    u = rng.random((1, 3, d.groups)).astype(np.float32)
    base = WM.loss_forward(p, d, cfg, WM.prepare_batch(raw, cfg), u)[0]
    raw2 = dict(raw, tau=raw["tau"] + 100.0)
    assert WM.loss_forward(p, d, cfg, WM.prepare_batch(raw2, cfg), u)[0] == base
    raw3 = dict(raw, tau_prev=raw["tau_prev"] + 100.0)
    assert WM.loss_forward(p, d, cfg, WM.prepare_batch(raw3, cfg), u)[0] != base


def test_raw_obs_inverts_preprocess_obs():
    cfg = make_config("default", {})
    raw = np.array([[12.5, -40.0, 150.0, 30.0], [-3.0, 7.0, 0.0, 300.0]])          # angle, velocity, 2 pressures
    np.testing.assert_allclose(WM.raw_obs(WM.preprocess_obs(raw, cfg), cfg), raw, rtol=1e-6)
