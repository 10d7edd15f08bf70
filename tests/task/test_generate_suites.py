"""Generators stay in range, are seeded, and the shipped suites load within their env ranges."""
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from tracker_lite.task import generate as g
from tracker_lite.task.suites import load_suite, suite_files
from hypothesis_profiles import examples


@settings(deadline=None, max_examples=examples(25))
@given(seed=st.integers(0, 10_000), step=st.floats(0.1, 8.0), lo=st.floats(-30, 10), width=st.floats(5, 60))
def test_random_moves_in_range_and_step_bounded(seed, step, lo, width):
    hi = lo + width
    t = g.random_moves(np.random.default_rng(seed), 120, lo, hi, step)
    a = t.angle_deg[:, 0]
    assert a.min() >= lo - 1e-9 and a.max() <= hi + 1e-9
    assert np.abs(np.diff(a)).max() <= step + 1e-9


@settings(deadline=None, max_examples=examples(15))
@given(seed=st.integers(0, 10_000), speed=st.sampled_from(list(g.HUMAN_SPEEDS)))
def test_human_like_smooth_and_in_range(seed, speed):
    t = g.human_like(np.random.default_rng(seed), 200, speed, 0.0, 40.0)
    a = t.angle_deg[:, 0]
    assert t.n_steps == 200 and a.min() >= 0 and a.max() <= 40
    assert np.abs(t.velocity_dps).max() < 150       # plausible for a finger


def test_generators_are_seeded():
    a = g.training_set(np.random.default_rng(3), "finger", 4, 100, 0, 40)
    b = g.training_set(np.random.default_rng(3), "finger", 4, 100, 0, 40)
    c = g.training_set(np.random.default_rng(4), "finger", 4, 100, 0, 40)
    assert all(np.array_equal(x.angle_deg, y.angle_deg) for x, y in zip(a, b))
    assert not np.array_equal(a[0].angle_deg, c[0].angle_deg)
    m = g.training_set(np.random.default_rng(3), "manip", 3, 50, -25, 40)
    assert len(m) == 3 and all(t.angle_deg.min() >= -25 for t in m)
    with pytest.raises(ValueError, match="unknown training-set kind"):
        g.training_set(np.random.default_rng(0), "hand", 1, 10, 0, 1)


@settings(deadline=None, max_examples=examples(15))
@given(seed=st.integers(0, 10_000), lo=st.floats(-30, 10), width=st.floats(20, 70))
def test_the_kinds_set_holds_jumps_fast_ramps_and_sines_inside_its_range(seed, lo, width):
    hi = lo + width
    ts = g.training_set(np.random.default_rng(seed), "kinds", 8, 200, lo, hi)
    for t in ts:
        assert t.angle_deg.min() >= lo - 1e-9 and t.angle_deg.max() <= hi + 1e-9
    moves, steps, ramps, sines = (ts[k::4] for k in range(4))
    assert all(np.abs(np.diff(t.angle_deg[:, 0])).max() <= 5.0 + 1e-9 for t in moves)
    jumps = [np.abs(np.diff(t.angle_deg[:, 0])) for t in steps]              # a step holds, then jumps
    assert all(np.count_nonzero(j > 1e-9) <= 200 // 15 and j.max() >= 0.03 * width - 1e-9 for j in jumps)
    for t in ramps:                                                         # one speed, turning at the ends
        v = np.abs(np.diff(t.angle_deg[:, 0]))
        assert np.median(v) > 0.5 - 1e-9 and np.median(v) <= 10.0 + 1e-9
    for t in sines:
        assert np.all(np.isfinite(t.velocity_dps)) and np.ptp(t.angle_deg) > 0.09 * width


def test_the_residual_on_the_manipulator_trains_on_kinds_and_everything_else_on_its_suites_targets():
    from tracker_lite.config import make_config
    from tracker_lite.task.suites import training_trajectories
    kinds = lambda c: {t.source.split("(")[0] for t in training_trajectories(c, 0)}              # noqa: E731
    assert kinds(make_config("default", {"ac.controller": "tracker+pid"})) == {
        "random_moves", "random_steps", "constant_velocity", "sine"}
    assert kinds(make_config("default")) == {"random_moves"}                                   # the paper's
    assert kinds(make_config("finger", {"ac.controller": "tracker+pid"})) == kinds(make_config("finger")) == {
        "human_like"}


def test_shapes_by_hand():
    s = g.staircase(7, 0, 10, 4.0, 2, 2.0)
    np.testing.assert_allclose(s.angle_deg[:, 0], [2, 2, 6, 6, 10, 10, 6])      # reverses at the top
    c = g.constant_velocity(5, 0, 2, 10.0)
    np.testing.assert_allclose(c.angle_deg[:, 0], [0, 1, 2, 1, 0])
    sn = g.sine(11, 5.0, 2.0, 1.0)
    assert sn.angle_deg[0, 0] == pytest.approx(5.0) and sn.velocity_dps[0, 0] == pytest.approx(4 * np.pi)


def test_shipped_suites():
    manip = load_suite("manip", (-25.0, 40.0))
    finger = load_suite("finger", (0.0, 40.0))
    assert len(manip) == 10 and [t.name for t in finger] == ["slow", "faster", "fast", "step"]
    for t in manip + finger:
        assert 200 <= t.n_steps <= 300 and t.comment, t.name
    with pytest.raises(ValueError, match="unknown suite"):
        suite_files("hand")


def test_shipped_files_are_what_the_seeded_script_makes(tmp_path):
    import importlib.util
    from tracker_lite.task.suites import trajectories_dir
    root = trajectories_dir()
    spec = importlib.util.spec_from_file_location("make_trajectories", root / "make_trajectories.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    mod.main(tmp_path)
    made = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*.csv"))
    assert len(made) == 14
    for rel in made:
        assert (tmp_path / rel).read_text() == (root / rel).read_text(), f"{rel} differs from the generator"
