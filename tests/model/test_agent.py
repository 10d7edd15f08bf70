"""Agent contract: one preprocessing path for acting and training, checkpoints, the ablation."""
from __future__ import annotations

import numpy as np
import pytest

from tracker_lite.config import make_config
from tracker_lite.model import world_model as WM
from tracker_lite.envs.spaces import action_to_kpa, kpa_to_action
from tracker_lite.model.agent import Agent
from tracker_lite.nn.tree import flatten


def fake_batch(rng, B, T, tau_dim=6):
    return {"obs": (rng.normal(size=(B, T, 4)) * [20, 100, 80, 80] + [0, 0, 150, 150]).astype(np.float32),
            "action": rng.uniform(-1, 1, (B, T, 2)).astype(np.float32), "reward": -rng.random((B, T)).astype(np.float32),
            "target": np.zeros((B, T, 2), np.float32), "tau": (rng.normal(size=(B, T, tau_dim)) * 20).astype(np.float32),
            "tau_prev": (rng.normal(size=(B, T, tau_dim)) * 20).astype(np.float32),
            "is_first": np.zeros((B, T), bool), "is_last": np.zeros((B, T), bool)}


@pytest.mark.parametrize("conditioned", [True, False])
def test_acting_and_training_share_preprocessing(conditioned):
    """DreamerV2 pitfall P4: the observation must be normalised identically on both paths."""
    cfg = make_config("tiny", {"model.condition_on_tau": conditioned,
                               "ac.reward_source": "decoded" if conditioned else "head"})
    rng = np.random.default_rng(0)
    b = fake_batch(rng, 2, 3)
    data = WM.prepare_batch(b, cfg)
    o, t = WM.model_inputs(b["obs"][:, 1], b["tau"][:, 1], cfg)
    np.testing.assert_array_equal(data["obs"][:, 1], o)
    np.testing.assert_array_equal(data["tau"][:, 1], t)
    np.testing.assert_allclose(o[:, 0], b["obs"][:, 1, 0] / cfg.task.angle_scale_deg, rtol=1e-6)


def test_ablation_puts_tau_in_the_observation_and_nowhere_else():
    cfg = make_config("tiny", {"model.condition_on_tau": False, "ac.reward_source": "head"})
    agent = Agent(cfg, seed=0)
    assert agent.d.obs == 4 + 2 * cfg.task.lookahead and agent.d.tau == 0
    assert agent.wm["rew"]["l0"]["w"].shape[0] == agent.d.feat           # reward head sees (h, z) only
    assert agent.actor["l0"]["w"].shape[0] == agent.d.feat
    m = agent.train(fake_batch(np.random.default_rng(1), 4, cfg.train.seq_len))
    assert np.isfinite(m["wm/loss"]) and np.isfinite(m["actor/loss"])
    carry, a = agent.act(agent.init_state(1), np.zeros((1, 4)), np.zeros((1, 6)))
    assert a.shape == (1, 2) and np.all(np.abs(a) <= 1)


def test_checkpoint_round_trip_is_bit_identical(tmp_path):
    cfg = make_config("tiny")
    a = Agent(cfg, seed=0)
    a.train(fake_batch(np.random.default_rng(2), 4, cfg.train.seq_len))
    a.save(tmp_path / "c.npz")
    b = Agent(cfg, seed=5)
    b.restore(tmp_path / "c.npz")
    for name in ("wm", "actor", "critic", "slow_critic"):
        for k, v in flatten(getattr(a, name)).items():
            np.testing.assert_array_equal(v, flatten(getattr(b, name))[k], err_msg=f"{name}/{k}")
    for part in ("wm", "actor", "critic"):
        assert a.opt[part]["t"] == b.opt[part]["t"]
        for k, v in flatten(a.opt[part]["m"]).items():
            np.testing.assert_array_equal(v, flatten(b.opt[part]["m"])[k])
    assert b.updates == a.updates == 1


def test_snapshot_load_reproduces_actions():
    cfg = make_config("tiny")
    a = Agent(cfg, seed=0)
    a.train(fake_batch(np.random.default_rng(3), 4, cfg.train.seq_len))
    b = Agent(cfg, seed=0)
    b.load(a.snapshot())
    obs, tau = np.array([[5.0, 0.0, 100.0, 50.0]]), np.full((1, 6), 10.0)
    a.rng, b.rng = np.random.default_rng(9), np.random.default_rng(9)
    assert np.array_equal(a.act(a.init_state(1), obs, tau)[1], b.act(b.init_state(1), obs, tau)[1])
    with pytest.raises(ValueError, match="shape"):
        Agent(make_config("tiny", {"model.deter": 8}), seed=0).load(a.snapshot())


def test_action_mapping_is_affine_and_safe():
    np.testing.assert_allclose(action_to_kpa(np.array([-1.0, 0.0, 1.0]), 300.0), [0.0, 150.0, 300.0])
    assert np.all(action_to_kpa(np.array([np.nan, np.inf, -np.inf, 7.0]), 300.0) == [0.0, 0.0, 0.0, 300.0])
    np.testing.assert_allclose(kpa_to_action(action_to_kpa(np.array([-0.5, 0.25]), 200.0), 200.0), [-0.5, 0.25], atol=1e-6)


def test_averaged_actor_is_the_deployed_policy_and_survives_checkpoints(tmp_path):
    rate = 0.25
    cfg = make_config("tiny", {"ac.actor_ema": rate})
    a = Agent(cfg, seed=0)
    before = {k: v.copy() for k, v in flatten(a.actor).items()}
    a.train(fake_batch(np.random.default_rng(3), 4, cfg.train.seq_len))
    after, avg = flatten(a.actor), flatten(a.actor_avg)
    for k in before:                                  # one step of avg <- avg + rate (actor - avg) from avg = actor
        np.testing.assert_allclose(avg[k], before[k] + rate * (after[k] - before[k]), rtol=1e-5, atol=1e-7)
    assert any(not np.array_equal(avg[k], after[k]) for k in avg)
    # evaluation acts with the average, exploration with the actor; the snapshot carries the average
    obs, tau = np.zeros((1, 4), np.float32), np.zeros((1, 6), np.float32)
    ref = Agent(make_config("tiny"), seed=0)
    ref.load({**{f"wm/{k}": v for k, v in flatten(a.wm).items()}, **{f"actor/{k}": v for k, v in avg.items()}})
    ref.rng, a.rng = np.random.default_rng(9), np.random.default_rng(9)
    np.testing.assert_array_equal(a.act(a.init_state(1), obs, tau)[1], ref.act(ref.init_state(1), obs, tau)[1])
    snap = a.snapshot()
    for k, v in avg.items():
        np.testing.assert_array_equal(snap[f"actor/{k}"], v)
    # checkpoints keep it; a checkpoint without one (a run that did not average) starts it at the actor
    a.save(tmp_path / "c.npz")
    b = Agent(cfg, seed=5)
    b.restore(tmp_path / "c.npz")
    for k, v in avg.items():
        np.testing.assert_array_equal(flatten(b.actor_avg)[k], v)
    plain = Agent(make_config("tiny"), seed=0)
    plain.train(fake_batch(np.random.default_rng(4), 4, cfg.train.seq_len))
    plain.save(tmp_path / "plain.npz")
    assert plain.actor_avg is None
    c = Agent(cfg, seed=1)
    c.restore(tmp_path / "plain.npz")
    for k, v in flatten(plain.actor).items():
        np.testing.assert_array_equal(flatten(c.actor_avg)[k], v)
    d = Agent(make_config("tiny"), seed=1)            # and a run without averaging ignores a saved average
    d.restore(tmp_path / "c.npz")
    assert d.actor_avg is None


@pytest.mark.parametrize("start_here", [True, False])
def test_imagination_can_keep_to_this_fittings_rows(monkeypatch, start_here):
    """finetune.start_in_this_fitting: imagination starts only from this fitting's rows; the world model sees every row."""
    from tracker_lite.model import agent as agent_mod
    cfg = make_config("tiny", {"finetune.start_in_this_fitting": start_here, "ac.start_states": 0})
    a = Agent(cfg, seed=0)
    B, T = 4, cfg.train.seq_len
    batch = fake_batch(np.random.default_rng(5), B, T)
    batch["this_fitting"] = np.array([False, True, False, True])
    seen = {}
    orig_wm, orig_img = a.train_world_model, agent_mod.AC.imagine_forward

    def wm_spy(b):
        out = orig_wm(b)
        seen["wm_rows"], seen["h_all"] = b["obs"].shape[0], out[1][0].copy()     # (B*T, deter)
        return out

    def img_spy(wm, d, actor, slow, cfg_, h, z, *rest):
        seen["h_start"] = h.copy()                                                # (n, deter)
        return orig_img(wm, d, actor, slow, cfg_, h, z, *rest)

    monkeypatch.setattr(a, "train_world_model", wm_spy)
    monkeypatch.setattr(agent_mod.AC, "imagine_forward", img_spy)
    a.train(batch)
    assert seen["wm_rows"] == B
    rows = np.repeat(np.arange(B), T)                                             # row of each B*T state
    expect = seen["h_all"][np.isin(rows, [1, 3])] if start_here else seen["h_all"]
    np.testing.assert_array_equal(np.sort(seen["h_start"], axis=0), np.sort(expect, axis=0))
    batch["this_fitting"][:] = False                      # no row of this fitting in the batch: all rows, not none
    a.train(batch)
    assert seen["h_start"].shape[0] == B * T


@pytest.mark.parametrize("gain", [False, True])
def test_a_widened_checkpoint_acts_as_its_base_and_then_learns_the_fitting(tmp_path, gain):
    """Fine-tuning with finetune.fitting_input: the base checkpoint gets c's row of W_in at zero (and, with
    finetune.fitting_gain, the rows of c * a; zero Adam moments), so the policy acts as the base's did;
    training on both fittings' rows then moves those rows."""
    from tracker_lite.model.fitting import widen_fitting_input
    base = Agent(make_config("tiny"), seed=0)
    base.train(fake_batch(np.random.default_rng(1), 4, base.cfg.train.seq_len))
    base.save(tmp_path / "c.npz")
    cfg = make_config("tiny", {"finetune.fitting_input": True, "finetune.fitting_gain": gain})
    with pytest.raises(ValueError, match="fitting_input"):
        widen_fitting_input(tmp_path / "c.npz", base.d)
    ft = Agent(cfg, seed=0)
    with pytest.raises(Exception, match="img_in"):
        ft.restore(tmp_path / "c.npz")                       # the base's shapes: refused until widened
    widen_fitting_input(tmp_path / "c.npz", ft.d)
    ft.restore(tmp_path / "c.npz")
    row = ft.d.stoch + ft.d.act
    assert ft.wm["img_in"]["w"].shape == (row + 1 + 2 * gain, ft.d.hidden) and not ft.wm["img_in"]["w"][row:].any()
    assert not ft.opt["wm"]["m"]["img_in"]["w"][row:].any() and ft.updates == base.updates
    np.testing.assert_array_equal(ft.wm["img_in"]["w"][:row], base.wm["img_in"]["w"])
    rng = np.random.default_rng(2)
    obs, tau = rng.normal(size=(1, 4)).astype(np.float32) * 10, rng.normal(size=(1, 6)).astype(np.float32)
    ca, cb = base.init_state(1), ft.init_state(1)
    base.rng, ft.rng = np.random.default_rng(3), np.random.default_rng(3)
    for _ in range(5):
        ca, a_base = base.act(ca, obs, tau)
        cb, a_ft = ft.act(cb, obs, tau)
        np.testing.assert_allclose(a_ft, a_base, atol=1e-6)
    batch = fake_batch(np.random.default_rng(4), 4, cfg.train.seq_len)
    batch["this_fitting"] = np.array([False, True, False, True])
    ft.train(batch)
    assert np.abs(ft.wm["img_in"]["w"][row:]).max(axis=1).min() > 0
    ft.save(tmp_path / "c2.npz")
    widen_fitting_input(tmp_path / "c2.npz", ft.d)          # a fine-tune of a fine-tune: c marks the newest fitting
    again = Agent(cfg, seed=0)
    again.restore(tmp_path / "c2.npz")
    assert not again.wm["img_in"]["w"][row:].any() and not again.opt["wm"]["v"]["img_in"]["w"][row:].any()
    np.testing.assert_array_equal(again.wm["img_in"]["w"][:row], ft.wm["img_in"]["w"][:row])


def test_the_acting_copy_acts_as_the_agent_and_holds_no_critic_or_optimiser():
    from tracker_lite.model.acting import ActingPolicy
    cfg = make_config("tiny", {"ac.actor_ema": 0.25})
    a = Agent(cfg, seed=0)
    a.train(fake_batch(np.random.default_rng(3), 4, cfg.train.seq_len))
    copy = ActingPolicy.from_agent(a, seed=9)
    assert not any(hasattr(copy, k) for k in ("critic", "slow_critic", "opt", "actor_avg"))
    obs, tau = np.array([[5.0, 0.0, 100.0, 50.0]]), np.full((1, 6), 10.0)
    a.rng = np.random.default_rng(9)
    ca, cc = a.init_state(1), copy.init_state(1)
    for _ in range(3):                                   # the deployed policy (the average), step after step
        ca, act_a = a.act(ca, obs, tau)
        cc, act_c = copy.act(cc, obs, tau)
        np.testing.assert_array_equal(act_a, act_c)
    snap = ActingPolicy.from_params(cfg, a.snapshot(), seed=9)      # what a snapshot file loads into
    copy = ActingPolicy.from_agent(a, seed=9)
    cs, cc = snap.init_state(1), copy.init_state(1)
    for _ in range(3):
        cs, act_s = snap.act(cs, obs, tau, explore=True)
        cc, act_c = copy.act(cc, obs, tau, explore=True)
        np.testing.assert_array_equal(act_s, act_c)
