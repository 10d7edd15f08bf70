"""Messages that say what is true: a damaged snapshot, an unknown participant, a rest band's ends and width."""
from __future__ import annotations

import os

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker_lite.cli import main
from tracker_lite.files import DamagedFileError, load_npz
from tracker_lite.run.policy import SNAPSHOT, policy_from_run
from tracker_lite.users.profile import band_text, ordered_band

from hypothesis_profiles import examples


@pytest.mark.parametrize("content", [os.urandom(600), b"\0" * 600, b"not an archive at all\n" * 20])
def test_a_damaged_snapshot_never_passes_on_numpys_unpickling_advice(tmp_path, content):
    (tmp_path / SNAPSHOT).write_bytes(content)
    with pytest.raises(DamagedFileError) as e:
        policy_from_run(tmp_path)
    msg = str(e.value)
    assert str(tmp_path / SNAPSHOT) in msg and "not a readable .npz file" in msg, msg
    assert "allow_pickle" not in msg and "unsafely" not in msg and "pickle.load" not in msg, msg


def test_an_object_array_is_refused_as_pickled_without_the_advice(tmp_path):
    np.savez(tmp_path / "x.npz", a=np.array([{"k": 1}], dtype=object))
    with pytest.raises(DamagedFileError) as e:
        load_npz(tmp_path / "x.npz")
    assert "key 'a' holds a pickled object; refusing to load it" in str(e.value)
    assert "allow_pickle" not in str(e.value)


@pytest.mark.parametrize("cmd", [["play", "trajectories/slow.csv", "--controller", "pid"],
                                 ["eval", "--suite", "finger", "--controller", "pid"]])
def test_an_unknown_participant_is_refused_before_any_gains_note(cmd):
    res = CliRunner().invoke(main, cmd + ["--participant", "nosuch"])
    assert res.exit_code == 2, res.output
    assert "unknown participant 'nosuch'" in res.output
    assert "with this preset and participant" not in res.output and "note:" not in res.output


def test_the_gains_note_names_a_command_that_runs():
    res = CliRunner().invoke(main, ["play", "trajectories/slow.csv", "--controller", "pid", "--preset", "finger",
                                    "--participant", "p3", "--reattach", "4"])
    assert res.exit_code == 0, res.output
    assert "run `tracker-lite tune-pid --preset finger --participant p3 --reattach 4`" in res.stderr, res.stderr


def test_crossed_rest_band_prints_low_to_high_with_zero_width():
    assert band_text(25.35, 24.68) == "25.02 .. 25.02 deg (width 0.00 deg)"
    assert band_text(24.68, 25.35) == "24.68 .. 25.35 deg (width 0.67 deg)"


@settings(max_examples=examples(200), deadline=None)
@given(st.floats(-40, 120), st.floats(-40, 120))
def test_a_band_is_always_low_to_high(a, b):
    lo, hi = ordered_band(a, b)
    assert lo <= hi and min(a, b) <= lo and hi <= max(a, b)
    text = band_text(a, b)
    left, right = text.split(" deg (width ")[0].split(" .. ")
    assert float(left) <= float(right) and not right.startswith("-0.00 ")
    assert float(text.split("(width ")[1].split(" ")[0]) >= 0
