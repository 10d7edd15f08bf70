"""Write an EpisodeLog as CSV (one row per control step) so a `play` run can be re-plotted and diffed."""
from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from ..files import atomic_write_text
from .svg import episode_figure


def episode_columns(n: int, m: int) -> list[str]:
    cols = ["t_s"]
    for j in range(n):
        p = "" if n == 1 else f"j{j}_"
        cols += [f"{p}target_deg", f"{p}angle_deg", f"{p}true_angle_deg", f"{p}velocity_dps"]
    cols += [f"p{i + 1}_kpa" for i in range(m)] + [f"u{i + 1}_kpa" for i in range(m)] + ["reward"]
    return cols


def _cell(v: float) -> str:
    return "" if not np.isfinite(v) else f"{v:.4f}"


def episode_csv_text(log) -> str:
    """CSV text: t_s, target/measured/true angle and velocity per joint, p*_kpa, u*_kpa (commands), reward."""
    n, m = log.angle_deg.shape[1], log.pressure_kpa.shape[1]
    buf = io.StringIO()
    frame = getattr(log, "frame", None)
    if frame:                             # a --user run: the angle frame every angle below is in
        buf.write(f"# frame: user {frame['user']}, zero offset {frame['zero_offset_deg']:+.3f} deg "
                  f"(subtracted from the sensor reading; true_angle_deg is the simulator's own frame); "
                  f"source {frame['source']}\n")
    if getattr(log, "stopped_by", None):
        buf.write(f"# stopped by {log.stopped_by} after {log.steps_completed} of {log.planned_steps} steps\n")
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(episode_columns(n, m))
    for t in range(log.n_steps):
        row = [f"{log.t_s[t]:.3f}"]
        for j in range(n):
            row += [_cell(log.target_deg[t, j]), _cell(log.angle_deg[t, j]), _cell(log.true_angle_deg[t, j]),
                    _cell(log.velocity_dps[t, j])]
        row += [_cell(v) for v in log.pressure_kpa[t]] + [_cell(v) for v in log.command_kpa[t]]
        row.append(_cell(log.reward[t]))
        w.writerow(row)
    return buf.getvalue()


def write_episode_csv(log, path) -> Path:
    """Write `log` to `path` atomically (empty cells where a value does not exist, e.g. the last command)."""
    return atomic_write_text(path, episode_csv_text(log))


def write_episode_svg(log, path, title: str | None = None) -> Path:
    """Write the episode figure (angle, error, pressures) to `path` atomically."""
    return atomic_write_text(path, episode_figure(log, title))
