"""SVG plot is valid XML with the expected series and caption; the episode CSV round-trips."""
import csv
import xml.etree.ElementTree as ET

import numpy as np

from tracker_lite.report.episode_log import episode_columns, write_episode_csv, write_episode_svg
from tracker_lite.report.svg import Panel, Series, nice_ticks, render
from tracker_lite.run.driver import EpisodeLog

SVG = "{http://www.w3.org/2000/svg}"


def small_log():
    T = 5
    t = np.arange(T) * 0.1
    target = np.array([[0.0], [1.0], [2.0], [3.0], [4.0]])
    angle = target + np.array([[0.0], [0.5], [-0.5], [1.0], [0.0]])
    cmd = np.full((T, 2), 30.0)
    cmd[-1] = np.nan
    rew = np.linspace(-1, 0, T)
    rew[0] = np.nan
    return EpisodeLog("demo", t, target, angle, np.zeros((T, 1)), angle.copy(), np.full((T, 2), 25.0), cmd, rew)


def test_nice_ticks():
    assert nice_ticks(0, 10, 5) == [0, 2, 4, 6, 8, 10]
    assert nice_ticks(-0.3, 0.3, 3) == [-0.2, 0.0, 0.2]


def test_render_breaks_lines_at_nan():
    y = np.array([0.0, 1.0, np.nan, 2.0, 3.0])
    svg = render([Panel("p", "y", [Series("s", np.arange(5.0), y)])], "title", "cap")
    root = ET.fromstring(svg)
    assert len(root.findall(f"{SVG}polyline")) == 2


def test_episode_svg(tmp_path):
    log = small_log()
    p = write_episode_svg(log, tmp_path / "e.svg")
    root = ET.fromstring(p.read_text())
    texts = " ".join(t.text or "" for t in root.iter(f"{SVG}text"))
    assert "target" in texts and "measured" in texts and "flexor measured" in texts
    assert f"MSE {log.mse:.1f}" in texts and "RMSE" in texts and "max |error| 1.00" in texts
    assert len(root.findall(f"{SVG}polyline")) >= 7       # target, measured, true, error, 2 x 2 pressures


def test_episode_csv(tmp_path):
    log = small_log()
    p = write_episode_csv(log, tmp_path / "e.csv")
    rows = list(csv.reader(p.open()))
    assert rows[0] == episode_columns(1, 2)
    assert rows[0][:4] == ["t_s", "target_deg", "angle_deg", "true_angle_deg"]
    assert len(rows) == 1 + log.n_steps
    last = dict(zip(rows[0], rows[-1]))
    assert last["u1_kpa"] == "" and float(last["angle_deg"]) == 4.0
    assert dict(zip(rows[0], rows[1]))["reward"] == ""


def test_play_plot_shows_measured_over_true_with_a_legend(tmp_path):
    log = small_log()                                    # true angle = measured here: the worst case for overlap
    root = ET.fromstring(write_episode_svg(log, tmp_path / "e.svg").read_text())
    texts = [t.text or "" for t in root.iter(f"{SVG}text")]
    assert "measured (what the controller sees)" in texts and "true (simulator only)" in texts
    lines = [p.get("stroke") for p in root.iter(f"{SVG}polyline")]
    assert lines.index("#7f7f7f") < lines.index("#d62728")     # the grey true line is drawn first, measured on top
    width = float(root.get("width"))
    legend = [t for t in root.iter(f"{SVG}text") if (t.text or "").startswith(("measured (", "true ("))]
    # the longest label (about 6.5 px a character at 12 px sans-serif) fits inside the figure
    assert all(float(t.get("x")) + 6.5 * len(t.text) <= width for t in legend)


def test_a_rig_plot_has_no_true_line(tmp_path):
    log = small_log()
    log.true_angle_deg[:] = np.nan
    root = ET.fromstring(write_episode_svg(log, tmp_path / "e.svg").read_text())
    texts = [t.text or "" for t in root.iter(f"{SVG}text")]
    assert "measured (what the controller sees)" in texts and not any(t.startswith("true") for t in texts)
