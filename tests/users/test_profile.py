"""User names and profiles: every bad name and every bad field is refused, with the field and the reason."""
import copy
import json
import math

import pytest
from click.testing import CliRunner
from hypothesis import given, settings
from hypothesis import strategies as st

from tracker_lite.cli import main
from tracker_lite.users.profile import (REQUIRED, ProfileError, UserNameError, check_user_name, load_profile,
                                        profile_path, save_profile, validate)
from hypothesis_profiles import examples

BAD_NAMES = ["", "../x", "..", ".", "/etc/passwd", "a/b", "a\\b", "a\x00b", "a b", "x" * 33, "ä", "a.json",
             "~root", "a\n", "\nb", "$HOME", "name;rm", "４２"]


@pytest.mark.parametrize("name", BAD_NAMES)
def test_bad_user_names_refused(name):
    with pytest.raises(UserNameError, match="user name"):
        check_user_name(name)


@pytest.mark.parametrize("name", ["alice", "p1", "P_2-b", "x" * 32, "-", "0"])
def test_plain_names_accepted(name, dirs):
    assert check_user_name(name) == name
    assert profile_path(name).parent == dirs[0].resolve()


@settings(deadline=None, max_examples=examples(150))
@given(st.text(max_size=40))
def test_name_rule_is_the_whitelist(name):
    ok = 1 <= len(name) <= 32 and all(c.isascii() and (c.isalnum() or c in "-_") for c in name)
    if ok:
        assert check_user_name(name) == name
    else:
        with pytest.raises(UserNameError):
            check_user_name(name)


@pytest.mark.parametrize("name", ["../x", "/etc/passwd", "", "a\x00b", "x" * 33, "a/../../b"])
@pytest.mark.parametrize("command", [["calibrate", "--yes"], ["finetune"], ["train", "--preset", "finger+tiny"],
                                     ["play", "trajectories/slow.csv"]])
def test_cli_refuses_bad_names_and_touches_no_file(tmp_path, dirs, monkeypatch, name, command):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "trajectories").mkdir()
    (tmp_path / "trajectories" / "slow.csv").write_text("t_s,mcp_deg\n0,1\n0.1,2\n")
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    res = CliRunner().invoke(main, command + ["--user", name])
    assert res.exit_code == 2, res.output
    assert "user name" in res.output and "--user" in res.output
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before


def test_round_trip(dirs, good_profile):
    d = good_profile()
    prof = validate(d)
    path = save_profile(prof)
    assert path == dirs[0].resolve() / "alice.json"
    back = load_profile("alice")
    assert back == prof and back.to_dict() == d
    assert json.loads(path.read_text()) == d
    assert not list(dirs[0].glob(".*.tmp"))          # atomic write left no temp file


def assert_refused(d, *words):
    with pytest.raises(ProfileError) as e:
        validate(d, "calibration/alice.json")
    for w in words:
        assert w in str(e.value), (w, str(e.value))


@pytest.mark.parametrize("key", REQUIRED)
def test_missing_field_refused(key, good_profile):
    d = good_profile()
    del d[key]
    assert_refused(d, "missing field", repr(key))


NUMERIC = ["rest_angle_deg", "zero_offset_deg", "device_ceiling_kpa", ("reachable_range_deg", 0),
           ("reachable_range_deg", 1), ("p_limit_kpa", 0), ("p_limit_kpa", 1), ("hysteresis_deg", 0),
           ("hysteresis_deg", 1)]


def _set(d, key, v):
    if isinstance(key, tuple):
        d[key[0]][key[1]] = v
        return f"{key[0]}[{key[1]}]"
    d[key] = v
    return key


@pytest.mark.parametrize("key", NUMERIC)
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_field_refused(key, bad, good_profile):
    d = good_profile()
    name = _set(d, key, bad)
    assert_refused(d, repr(name), "not finite")


@pytest.mark.parametrize("key", NUMERIC)
@pytest.mark.parametrize("bad", ["12", None, True, [1.0]])
def test_non_numeric_field_refused(key, bad, good_profile):
    d = good_profile()
    name = _set(d, key, bad)
    assert_refused(d, repr(name), "must be a number")


@pytest.mark.parametrize("rng, word", [([-60.0, 40.0], "anatomical"), ([0.0, 130.0], "anatomical"),
                                       ([10.0, 12.0], "less than"), ([40.0, 0.0], "less than")])
def test_range_outside_norms_refused(rng, word, good_profile):
    d = good_profile()
    d["reachable_range_deg"] = rng
    d["rest_angle_deg"] = sum(rng) / 2
    assert_refused(d, "'reachable_range_deg'", word)


@pytest.mark.parametrize("limits, ceiling", [([300.0, 600.0], 500.0), ([450.0, 300.0], 400.0),
                                             ([300.0, 300.0], 250.0)])
def test_limit_above_ceiling_refused(limits, ceiling, good_profile):
    d = good_profile()
    d["p_limit_kpa"], d["device_ceiling_kpa"] = limits, ceiling
    assert_refused(d, "'p_limit_kpa[", "is above the device ceiling", "with a lower --max-kpa")


@pytest.mark.parametrize("limits, which", [([0.0, 300.0], 0), ([-5.0, 300.0], 0), ([300.0, -0.5], 1)])
def test_limit_not_positive_says_so_and_not_ceiling(limits, which, good_profile):
    d = good_profile()
    d["p_limit_kpa"] = limits
    with pytest.raises(ProfileError) as e:
        validate(d, "calibration/alice.json")
    msg = str(e.value)
    assert f"'p_limit_kpa[{which}]'" in msg and "must be above 0 kPa" in msg, msg
    assert "ceiling" not in msg and "lower --max-kpa" not in msg, msg


def test_other_bad_fields_refused(good_profile):
    cases = [("format", "other", "'format'"), ("version", 2, "'version'"), ("user", "../x", "'user'"),
             ("user", "bob", "belongs to"), ("rig", {"kind": "toaster"}, "'rig'"), ("rig", "sim", "'rig'"),
             ("created_at", "", "'created_at'"), ("created_at", 5, "'created_at'"),
             ("rest_angle_deg", 80.0, "'rest_angle_deg'"), ("zero_offset_deg", 45.0, "'zero_offset_deg'"),
             ("hysteresis_deg", [-1.0, 2.0], "'hysteresis_deg[0]'"), ("p_limit_kpa", [300.0], "'p_limit_kpa'"),
             ("device_ceiling_kpa", 0.0, "'device_ceiling_kpa'"), ("measured", [], "'measured'"),
             ("history", {}, "'history'"), ("bogus", 1, "unknown field 'bogus'")]
    for key, v, word in cases:
        d = good_profile()
        d[key] = v
        with pytest.raises(ProfileError) as e:
            validate(d, "calibration/alice.json", expect_user="alice")
        assert word in str(e.value), (key, str(e.value))


def test_bad_measurement_refused(good_profile):
    d = good_profile()
    d["measured"]["ramps"][0]["up"]["angle_deg"] = [1.0, math.nan, 2.0]
    assert_refused(d, "measured.ramps[0].up.angle_deg[1]", "not finite")
    d = good_profile()
    d["measured"]["ramps"][0]["down"]["angle_deg"] = [1.0]
    assert_refused(d, "measured.ramps[0].down", "equal-length")
    d = good_profile()
    d["rig"]["gain"] = math.inf
    assert_refused(d, "'rig.gain'", "not finite")


def test_bad_files_refused_on_load(dirs, good_profile):
    cal = dirs[0]
    cal.mkdir()
    with pytest.raises(ProfileError, match="no calibration profile.*calibrate --user alice"):
        load_profile("alice")
    (cal / "alice.json").write_text("{not json")
    with pytest.raises(ProfileError, match="not readable JSON"):
        load_profile("alice")
    text = json.dumps(good_profile()).replace('"rest_angle_deg": 20.0', '"rest_angle_deg": NaN')
    (cal / "alice.json").write_text(text)
    with pytest.raises(ProfileError, match="'rest_angle_deg' is not finite"):
        load_profile("alice")
    (cal / "alice.json").write_text(json.dumps(good_profile("bob")))
    with pytest.raises(ProfileError, match="belongs to 'alice'"):
        load_profile("alice")
    with pytest.raises(UserNameError):
        load_profile("../alice")


def test_save_refuses_invalid_and_writes_nothing(dirs, good_profile):
    prof = validate(good_profile())
    bad = copy.deepcopy(prof)
    bad.p_limit_kpa = [300.0, 501.0]
    with pytest.raises(ProfileError, match="p_limit_kpa"):
        save_profile(bad)
    assert not dirs[0].exists() or not list(dirs[0].iterdir())


def test_shipped_example_is_valid():
    from pathlib import Path
    path = Path(__file__).resolve().parents[2] / "calibration" / "example.json"
    prof = validate(json.loads(path.read_text()), str(path), expect_user="example")
    assert prof.rig["participant"] == "p1" and prof.reachable_range_deg[0] < 0 < 40 < prof.reachable_range_deg[1]
