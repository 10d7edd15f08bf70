"""The residual's evidence gate (model/evidence.py): where real episodes saw it win, and nowhere else."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from tracker_lite.model import evidence as EV

D = 6


def _ev(windows, adv):
    return EV.Evidence(np.asarray(windows, np.float32).reshape(-1, D), np.asarray(adv, np.float32))


def _gate(q, ev):
    return EV.trajectory_gate(np.asarray(q, np.float32).reshape(-1, D), ev)


def test_no_evidence_is_the_envelope_alone_and_an_empty_one_is_the_pid():
    q = np.random.default_rng(0).normal(size=(5, D)).astype(np.float32)
    assert _gate(q, None) == 1.0
    assert _gate(q, _ev(np.zeros((0, D)), np.zeros(0))) == 0.0


def test_the_gate_follows_the_neighbours_net_advantage():
    rng = np.random.default_rng(1)
    base = np.array([0.0, 0.1, 0.2, 0.5, 0.5, 0.5], np.float32)
    near = base + 0.01 * rng.normal(size=(20, D)).astype(np.float32)
    won, lost = _ev(near, np.full(20, 0.4)), _ev(near, np.full(20, -0.4))
    assert _gate(base, won) == 1.0
    assert _gate(base, lost) == 0.0
    mixed = _ev(near, np.where(np.arange(20) < 12, 1.0, -1.0))      # net share 0.2: half on
    assert _gate(base, mixed) == pytest.approx(0.5, abs=1e-5)
    far = -base                                                     # no real episode looked like this window
    assert _gate(far, won) == 0.0
    lone = _ev(near[:EV.MIN_NEIGHBOURS - 1], np.full(EV.MIN_NEIGHBOURS - 1, 1.0))
    assert _gate(base, lone) == 0.0


def test_neighbourhoods_are_relative_a_large_jump_is_like_a_slightly_larger_one():
    jump = np.array([0.0, 0.0, 0.6, 0.6, 0.3, 0.0], np.float32)
    ev = _ev(np.stack([1.2 * jump, 1.15 * jump]), [1.0, 1.0])       # 0.17 and 0.13 away, within 0.3 x |q|
    assert _gate(jump, ev) == 1.0
    small = 0.1 * jump                                              # the same distance is far for a small window
    assert _gate(small, _ev(np.stack([small + 0.15 * jump, small + 0.16 * jump]), [1.0, 1.0])) == 0.0


def test_the_decision_is_the_trajectorys_a_phase_that_won_inside_a_losing_movement_is_off():
    a = np.array([0.0, 0.1, 0.2, 0.5, 0.5, 0.5], np.float32)           # two phases of one movement
    b = np.array([0.0, -0.1, -0.2, -0.5, -0.5, -0.5], np.float32)
    ev = _ev(np.concatenate([np.repeat(a[None], 10, 0), np.repeat(b[None], 10, 0)]),
             np.concatenate([np.full(10, 0.2), np.full(10, -1.0)]))      # phase a won a little, b lost a lot
    assert _gate(a, ev) == 1.0                                          # alone, phase a would be on
    movement = np.stack([a, b] * 15)                                    # a b a b ...: the movement loses
    assert _gate(movement, ev) == 0.0
    still = np.zeros((40, D), np.float32)                               # still windows weigh nothing
    assert _gate(np.concatenate([movement, still]), ev) == 0.0 and _gate(np.concatenate([a[None], still]), ev) == 1.0
    novel = np.concatenate([a[None], np.repeat(-3 * a[None], 2, 0)])    # mostly unlike any evidence: new, the PID
    assert _gate(novel, ev) == 0.0


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_the_gate_is_in_0_1_and_flipping_every_advantage_never_keeps_it_on(seed):
    rng = np.random.default_rng(seed)
    w = rng.normal(scale=0.3, size=(40, D)).astype(np.float32)
    a = rng.normal(size=40).astype(np.float32)
    q = np.concatenate([w[rng.choice(40, 10)] + 0.02 * rng.normal(size=(10, D)).astype(np.float32),
                        rng.normal(scale=0.3, size=(10, D)).astype(np.float32)])
    g, g_flip = _gate(q, _ev(w, a)), _gate(q, _ev(w, -a))
    assert 0 <= g <= 1 and 0 <= g_flip <= 1
    assert not (g > 0 and g_flip > 0)                                # a net win and a net loss cannot both be on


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
