"""The residual's evidence gate (model/evidence.py): where real episodes saw it win, and nowhere else."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from tracker_lite.model import evidence as EV

D = 6


def _ev(windows, adv):
    return EV.Evidence(np.asarray(windows, np.float32).reshape(-1, D), np.asarray(adv, np.float32))


def _gate(q, ev, pool=None):
    return EV.pooled_gate(np.asarray(q, np.float32), ev, pool)[0]


def test_no_evidence_is_the_envelope_alone_and_an_empty_one_is_the_pid():
    q = np.random.default_rng(0).normal(size=(5, D)).astype(np.float32)
    assert np.all(_gate(q, None) == 1.0) and EV.pooled_gate(q, None, None)[1] is None
    assert np.all(_gate(q, _ev(np.zeros((0, D)), np.zeros(0))) == 0.0)


def test_the_gate_follows_the_neighbours_net_advantage():
    rng = np.random.default_rng(1)
    base = np.array([0.0, 0.1, 0.2, 0.5, 0.5, 0.5], np.float32)
    near = base + 0.01 * rng.normal(size=(20, D)).astype(np.float32)
    won, lost = _ev(near, np.full(20, 0.4)), _ev(near, np.full(20, -0.4))
    assert _gate(base[None], won)[0] == 1.0
    assert _gate(base[None], lost)[0] == 0.0
    mixed = _ev(near, np.where(np.arange(20) < 11, 1.0, -1.0))      # net share 0.1: the residual is off
    assert _gate(base[None], mixed)[0] == 0.0
    far = -base                                                     # no real episode looked like this window
    assert _gate(far[None], won)[0] == 0.0
    lone = _ev(near[:EV.MIN_NEIGHBOURS - 1], np.full(EV.MIN_NEIGHBOURS - 1, 1.0))
    assert _gate(base[None], lone)[0] == 0.0


def test_neighbourhoods_are_relative_a_large_jump_is_like_a_slightly_larger_one():
    jump = np.array([0.0, 0.0, 0.6, 0.6, 0.3, 0.0], np.float32)
    ev = _ev(np.stack([1.2 * jump, 1.15 * jump]), [1.0, 1.0])       # 0.17 and 0.13 away, within 0.3 x |q|
    assert _gate(jump[None], ev)[0] == 1.0
    small = 0.1 * jump                                              # the same distance is far for a small window
    assert _gate(small[None], _ev(np.stack([small + 0.15 * jump, small + 0.16 * jump]), [1.0, 1.0]))[0] == 0.0


def test_the_decision_is_the_movements_a_phase_that_won_inside_a_losing_movement_stays_off():
    a = np.array([0.0, 0.1, 0.2, 0.5, 0.5, 0.5], np.float32)           # two phases of one movement
    b = np.array([0.0, -0.1, -0.2, -0.5, -0.5, -0.5], np.float32)
    ev = _ev(np.concatenate([np.repeat(a[None], 10, 0), np.repeat(b[None], 10, 0)]),
             np.concatenate([np.full(10, 0.2), np.full(10, -1.0)]))      # phase a won a little, b lost a lot
    assert _gate(a[None], ev)[0] == 1.0                                 # alone, phase a would be on
    pool = None
    for k in range(30):                                                 # a b a b ...: the movement loses
        g, pool = EV.pooled_gate((a if k % 2 == 0 else b)[None], ev, pool)
    assert g[0] == 0.0 and pool["net"][0] < 0
    still = np.zeros((1, D), np.float32)                                # a still target leaves the pool alone
    g2, pool2 = EV.pooled_gate(still, ev, pool)
    assert pool2["net"][0] == pool["net"][0] and g2[0] == 0.0


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_the_gate_is_in_0_1_and_flipping_every_advantage_never_keeps_it_on(seed):
    rng = np.random.default_rng(seed)
    w = rng.normal(scale=0.3, size=(40, D)).astype(np.float32)
    a = rng.normal(size=40).astype(np.float32)
    qs = rng.normal(scale=0.3, size=(12, 3, D)).astype(np.float32)    # 12 steps of 3 episodes side by side
    pool = flip = None
    for q in qs:
        g, pool = EV.pooled_gate(q, _ev(w, a), pool)
        g_flip, flip = EV.pooled_gate(q, _ev(w, -a), flip)
        assert np.all((g >= 0) & (g <= 1)) and np.all((g_flip >= 0) & (g_flip <= 1))
        assert not np.any((g > 0) & (g_flip > 0))                  # a net win and a net loss cannot both be on


def test_paired_advantage_counts_the_next_W_steps():
    e_pid = np.array([np.nan, 1, 1, 1, 1, 1, 1, 1.0])
    e_res = np.array([np.nan, 0, 1, 1, 1, 1, 1, 0.0])               # better at steps 1 and 7
    adv = EV.paired_advantage(e_pid, e_res)                          # adv_t: steps t+1 .. t+W
    assert adv.shape == (7,)
    assert adv[0] == pytest.approx(1 / EV.W)                        # steps 1..5
    assert adv[1] == pytest.approx(0.0)                             # steps 2..6
    assert adv[-1] == pytest.approx(1.0)                            # step 7 alone, the last


def test_evidence_round_trips_through_a_snapshot_tree_and_bad_shapes_are_named():
    ev = _ev(np.ones((3, D)), [1.0, -1.0, 0.5])
    flat = ev.flat()
    back = EV.from_tree({k.split("/", 1)[1]: v for k, v in flat.items()}, D)
    assert np.array_equal(back.windows, ev.windows) and np.array_equal(back.advantage, ev.advantage)
    assert EV.from_tree({"envelope": np.ones(D)}, D) is None
    with pytest.raises(ValueError, match="must be"):
        EV.from_tree({"evidence_windows": np.ones((3, D + 1)), "evidence_advantage": np.ones(3)}, D)
    with pytest.raises(ValueError, match="finite"):
        _ev(np.ones((1, D)), [np.nan])
