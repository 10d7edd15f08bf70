"""Trajectory CSV: round trip, velocities, resampling, and every rejection rule with row, column and reason."""

import numpy as np
import pytest

from tracker_lite.task.trajectory import Trajectory, TrajectoryError, from_angles, load_csv, save_csv

GOOD = "t_s,mcp_deg,mcp_dps\n0.0,10,0\n0.1,11,10\n0.2,12,10\n"


def write(tmp_path, text, name="traj.csv"):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def test_load_good_file(tmp_path):
    t = load_csv(write(tmp_path, "# made by hand\n" + GOOD))
    assert t.joints == ("mcp",)
    np.testing.assert_allclose(t.t_s, [0.0, 0.1, 0.2])
    np.testing.assert_allclose(t.angle_deg[:, 0], [10, 11, 12])
    np.testing.assert_allclose(t.velocity_dps[:, 0], [0, 10, 10])
    assert t.comment == "made by hand" and not t.resampled and t.name == "traj"


def test_velocity_from_finite_differences_when_absent(tmp_path):
    t = load_csv(write(tmp_path, "t_s,mcp_deg\n0.0,10\n0.1,12\n0.2,11\n"))
    np.testing.assert_allclose(t.velocity_dps[:, 0], [0.0, 20.0, -10.0])


def test_two_joints_mixed_velocity_columns(tmp_path):
    t = load_csv(write(tmp_path, "t_s,mcp_deg,mcp_dps,pip_deg\n0,1,0,5\n0.1,2,9,6\n"))
    assert t.joints == ("mcp", "pip") and t.angle_deg.shape == (2, 2)
    np.testing.assert_allclose(t.velocity_dps, [[0, 0], [9, 10]])


def test_round_trip(tmp_path):
    a = from_angles("x", np.array([0.0, 1.5, -2.25, 3.0]), comment="line one\nline two")
    p = save_csv(a, tmp_path / "x.csv")
    b = load_csv(p)
    np.testing.assert_allclose(b.angle_deg, a.angle_deg)
    np.testing.assert_allclose(b.velocity_dps, a.velocity_dps)
    assert b.comment == "line one\nline two"


def test_resampled_to_100ms_with_warning(tmp_path):
    p = write(tmp_path, "t_s,mcp_deg\n0.0,0\n0.05,1\n0.10,2\n0.15,3\n0.20,4\n")
    with pytest.warns(UserWarning, match="resampled"):
        t = load_csv(p)
    assert t.resampled
    np.testing.assert_allclose(t.t_s, [0.0, 0.1, 0.2])
    np.testing.assert_allclose(t.angle_deg[:, 0], [0, 2, 4])


@pytest.mark.parametrize("text, row, column, reason", [
    ("time,mcp_deg\n0,1\n0.1,2\n", 1, "column 1 (time)", "missing column t_s"),
    ("t_s,mcp_deg,foo\n0,1,2\n0.1,2,2\n", 1, "column 3 (foo)", "extra column"),
    ("t_s,mcp_deg,mcp_deg\n0,1,1\n0.1,2,2\n", 1, "column 3 (mcp_deg)", "extra column, duplicate"),
    ("t_s,mcp_dps\n0,1\n0.1,2\n", 1, "column 2 (mcp_dps)", "velocity column without its angle column"),
    ("t_s\n0\n0.1\n", 1, "column 2", "missing column <joint>_deg"),
    ("t_s,mcp_deg\n0,1\n0.1\n", 3, "column 2 (mcp_deg)", "missing cell"),
    ("t_s,mcp_deg\n0,1\n0.1,2,3\n", 3, "column 3", "extra cell"),
    ("t_s,mcp_deg\n0,1\n0.1,abc\n", 3, "column 2 (mcp_deg)", "not a number: 'abc'"),
    ("t_s,mcp_deg\n0,1\n0.1,nan\n", 3, "column 2 (mcp_deg)", "not a finite number"),
    ("t_s,mcp_deg\n0,1\n0.1,inf\n", 3, "column 2 (mcp_deg)", "not a finite number"),
    ("t_s,mcp_deg\n0,1\n0.1,2\n0.1,3\n", 4, "column 1 (t_s)", "time not strictly increasing"),
    ("t_s,mcp_deg\n0,1\n0.1,2\n0.05,3\n", 4, "column 1 (t_s)", "time not strictly increasing"),
    ("t_s,mcp_deg\n0,1\n0.1,45\n", 3, "column 2 (mcp_deg)", "outside the allowed range [-25, 40]"),
    ("t_s,mcp_deg\n0,1\n0.1,-30\n", 3, "column 2 (mcp_deg)", "outside the allowed range"),
    ("t_s,mcp_deg,mcp_dps\n0,1,0\n0.1,2,500\n", 3, "column 3 (mcp_dps)", "speed 500 deg/s beyond"),
    ("t_s,mcp_deg\n0,-20\n0.1,30\n", 3, "column 2 (mcp_deg)", "moving 500 deg/s since the previous row"),
    ("t_s,mcp_deg\n0,1\n", 2, "column 1 (t_s)", "at least 2 data rows"),
    ("", 1, "column 1", "missing header"),
    ("t_s,mcp_deg\n0,1\n# late comment\n0.1,2\n", 3, "column 1", "comment line after the header"),
])
def test_rejections_name_row_column_reason(tmp_path, text, row, column, reason):
    p = write(tmp_path, text)
    with pytest.raises(TrajectoryError) as ei:
        load_csv(p, angle_range_deg=(-25.0, 40.0), max_speed_dps=400.0)
    msg = str(ei.value)
    assert msg.startswith(f"{p}: row {row}, {column}"), msg
    assert reason in msg, msg


def test_wrong_joint_count_is_refused(tmp_path):
    p = write(tmp_path, "t_s,mcp_deg,pip_deg\n0,1,1\n0.1,2,2\n")
    with pytest.raises(TrajectoryError, match=r"row 1, column 3: extra joint columns"):
        load_csv(p, n_joints=1)
    with pytest.raises(TrajectoryError, match=r"missing joint columns"):
        load_csv(write(tmp_path, GOOD, "one.csv"), n_joints=2)


def test_row_numbers_count_comment_lines(tmp_path):
    p = write(tmp_path, "# a\n# b\nt_s,mcp_deg\n0,1\n0.1,x\n")
    with pytest.raises(TrajectoryError, match=r"row 5, column 2"):
        load_csv(p)


def test_nothing_half_loaded_on_late_error(tmp_path):
    rows = "".join(f"{0.1 * i:.1f},{i % 10}\n" for i in range(50)) + "5.0,bad\n"
    p = write(tmp_path, "t_s,mcp_deg\n" + rows)
    with pytest.raises(TrajectoryError, match="row 52"):
        load_csv(p)


def test_unreadable_file(tmp_path):
    with pytest.raises(TrajectoryError, match="cannot read"):
        load_csv(tmp_path / "nope.csv")


def test_dataclass_checks_shapes():
    with pytest.raises(TrajectoryError, match="angle_deg has shape"):
        Trajectory("x", np.zeros(3), np.zeros((2, 1)), np.zeros((3, 1)), ("mcp",))
