"""Target trajectories: the `Trajectory` record and its CSV format.

File format (UTF-8, stdlib csv):

    # optional comment lines (how the file was made), anywhere before the header
    t_s,mcp_deg,mcp_dps
    0.0,10.0,0.0
    0.1,10.5,5.0
    ...

The first column is `t_s` (seconds, strictly increasing); then one `<joint>_deg` column per
joint, each optionally followed by its `<joint>_dps` column (deg/s). Without velocity columns
the target velocity is the backward finite difference of the angle (zero in the first row),
matching how the observation's velocity is measured. Rows are one 100 ms control step apart;
other spacings are linearly resampled onto the 100 ms grid, with a warning and
`Trajectory.resampled = True`.

Errors name the file, the row (the 1-based line number in the file, as an editor shows it),
the column and the reason; nothing is returned unless the whole file is valid.
"""
from __future__ import annotations

import csv
import io
import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..files import atomic_write_text

PERIOD_S = 0.1                       # one row per control step (paper: 100 ms)
MAX_CSV_BYTES = 10_000_000           # ~ a day of 100 ms rows; a bigger file is not a trajectory
MAX_ACCEL_DPS2 = 4000.0              # from rest to the 400 deg/s speed limit within one period
# A plain decimal number, ASCII only: Python's float() also takes 'nan', 'inf', '1e309' (-> inf),
# '1_000' and full-width digits, none of which a person means in a trajectory file.
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d{1,3})?", re.ASCII)
_SPACING_TOL = 1e-3                  # relative tolerance on the row spacing before resampling


class TrajectoryError(ValueError):
    """A trajectory file or array is invalid; the message says where and why."""


@dataclass(frozen=True)
class Trajectory:
    """Target angles and velocities of n joints at T control steps (rows 100 ms apart)."""

    name: str
    t_s: np.ndarray                  # (T,) float64, seconds
    angle_deg: np.ndarray            # (T, n) float64
    velocity_dps: np.ndarray         # (T, n) float64
    joints: tuple[str, ...]
    source: str = ""                 # where it came from: a path or a generator description
    resampled: bool = False          # True when the file's rows were resampled to 100 ms
    comment: str = field(default="", compare=False)  # header comment lines, joined

    def __post_init__(self) -> None:
        T = len(self.t_s)
        n = len(self.joints)
        for key, arr, shape in (("t_s", self.t_s, (T,)), ("angle_deg", self.angle_deg, (T, n)),
                                ("velocity_dps", self.velocity_dps, (T, n))):
            if np.shape(arr) != shape:
                raise TrajectoryError(f"trajectory {self.name!r}: {key} has shape {np.shape(arr)}, expected {shape}")
        if T < 2:
            raise TrajectoryError(f"trajectory {self.name!r}: needs at least 2 rows, has {T}")

    @property
    def n_steps(self) -> int:
        return len(self.t_s)

    @property
    def n_joints(self) -> int:
        return len(self.joints)


def finite_difference_velocity(angle_deg: np.ndarray, period_s: float = PERIOD_S) -> np.ndarray:
    """Backward difference (deg/s) of (T, n) angles; the first row gets zero velocity."""
    vel = np.zeros_like(angle_deg, dtype=np.float64)
    vel[1:] = np.diff(angle_deg, axis=0) / period_s
    return vel


def from_angles(name: str, angle_deg: np.ndarray, joints: tuple[str, ...] = ("mcp",), source: str = "",
                velocity_dps: np.ndarray | None = None, comment: str = "") -> Trajectory:
    """Build a Trajectory on the 100 ms grid from (T,) or (T, n) angles."""
    a = np.asarray(angle_deg, dtype=np.float64)
    if a.ndim == 1:
        a = a[:, None]
    vel = finite_difference_velocity(a) if velocity_dps is None else np.asarray(velocity_dps, np.float64).reshape(a.shape)
    t = np.round(np.arange(len(a)) * PERIOD_S, 10)
    return Trajectory(name, t, a, vel, tuple(joints), source, False, comment)


# ----------------------------------------------------------------------------------- loading
def _parse_header(path: str, row: int, header: list[str]) -> tuple[list[str], list[tuple[str, int, int | None]]]:
    """Return (columns, [(joint, deg_col, dps_col or None)]) or raise naming the bad column."""
    cols = [c.strip() for c in header]
    if not cols or cols[0] != "t_s":
        got = cols[0] if cols else "(empty)"
        raise TrajectoryError(f"{path}: row {row}, column 1 ({got}): missing column t_s; the header must start with t_s")
    seen: dict[str, int] = {}
    joints: list[tuple[str, int, int | None]] = []
    for c, name in enumerate(cols):
        where = f"{path}: row {row}, column {c + 1} ({name or '(empty)'})"
        if name in seen:
            raise TrajectoryError(f"{where}: extra column, duplicate of column {seen[name] + 1}")
        seen[name] = c
        if c == 0:
            continue
        if name.endswith("_deg") and len(name) > 4:
            joints.append((name[:-4], c, None))
        elif name.endswith("_dps") and len(name) > 4:
            joint = name[:-4]
            if not joints or joints[-1][0] != joint or joints[-1][2] is not None:
                raise TrajectoryError(f"{where}: velocity column without its angle column; put {joint}_deg right before it")
            joints[-1] = (joint, joints[-1][1], c)
        else:
            raise TrajectoryError(f"{where}: extra column; expected t_s, then <joint>_deg[,<joint>_dps] per joint")
    if not joints:
        raise TrajectoryError(f"{path}: row {row}, column 2: missing column <joint>_deg (at least one joint)")
    return cols, joints


def _read_rows(path: str, text: str) -> tuple[list[str], int, list[tuple[int, list[str]]], list[str]]:
    """Split the file into comment lines, the header (with its row number) and data rows."""
    comments: list[str] = []
    header: list[str] | None = None
    header_row = 0
    rows: list[tuple[int, list[str]]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped:
            continue
        if stripped.startswith("#"):
            if header is None:
                comments.append(stripped.lstrip("#").strip())
                continue
            raise TrajectoryError(f"{path}: row {lineno}, column 1: comment line after the header; move it to the top")
        cells = next(csv.reader([line]))
        if header is None:
            header, header_row = cells, lineno
        else:
            rows.append((lineno, cells))
    if header is None:
        raise TrajectoryError(f"{path}: row 1, column 1: missing header t_s,<joint>_deg,... (file is empty)")
    return header, header_row, rows, comments


def _parse_cells(path: str, cols: list[str], rows: list[tuple[int, list[str]]]) -> np.ndarray:
    """(T, C) float64 values; raise on a missing, extra, non-numeric or non-finite cell."""
    out = np.empty((len(rows), len(cols)), dtype=np.float64)
    for r, (lineno, cells) in enumerate(rows):
        if len(cells) < len(cols):
            c = len(cells)
            raise TrajectoryError(f"{path}: row {lineno}, column {c + 1} ({cols[c]}): missing cell "
                                  f"(row has {len(cells)} cells, header has {len(cols)})")
        if len(cells) > len(cols):
            raise TrajectoryError(f"{path}: row {lineno}, column {len(cols) + 1}: extra cell "
                                  f"(row has {len(cells)} cells, header has {len(cols)})")
        for c, cell in enumerate(cells):
            if not cell.strip():
                raise TrajectoryError(f"{path}: row {lineno}, column {c + 1} ({cols[c]}): empty cell")
            try:
                v = float(cell)
            except ValueError:
                raise TrajectoryError(f"{path}: row {lineno}, column {c + 1} ({cols[c]}): "
                                      f"not a number: {cell.strip()!r}") from None
            if not math.isfinite(v):
                raise TrajectoryError(f"{path}: row {lineno}, column {c + 1} ({cols[c]}): "
                                      f"not a finite number: {cell.strip()!r}")
            if not _NUMBER.fullmatch(cell.strip()):
                raise TrajectoryError(f"{path}: row {lineno}, column {c + 1} ({cols[c]}): not a plain decimal "
                                      f"number: {cell.strip()!r} (write e.g. 12.5 or -3e-2)")
            out[r, c] = v
    return out


def _check_values(path: str, cols: list[str], joints, rows, data: np.ndarray,
                  angle_range_deg, max_speed_dps: float) -> None:
    """Time strictly increasing, angles in range, speeds (given and implied) within the limit."""
    t = data[:, 0]
    for r in range(1, len(t)):
        if not t[r] > t[r - 1]:
            raise TrajectoryError(f"{path}: row {rows[r][0]}, column 1 (t_s): time not strictly increasing "
                                  f"({t[r]:g} s after {t[r - 1]:g} s)")
    for joint, cd, cv in joints:
        a = data[:, cd]
        if angle_range_deg is not None:
            lo, hi = float(angle_range_deg[0]), float(angle_range_deg[1])
            bad = np.flatnonzero((a < lo) | (a > hi))
            if bad.size:
                r = bad[0]
                raise TrajectoryError(f"{path}: row {rows[r][0]}, column {cd + 1} ({cols[cd]}): angle {a[r]:g} deg "
                                      f"outside the allowed range [{lo:g}, {hi:g}] deg")
        if cv is not None:
            bad = np.flatnonzero(np.abs(data[:, cv]) > max_speed_dps)
            if bad.size:
                r = bad[0]
                raise TrajectoryError(f"{path}: row {rows[r][0]}, column {cv + 1} ({cols[cv]}): speed {data[r, cv]:g} "
                                      f"deg/s beyond the allowed {max_speed_dps:g} deg/s")
        implied = np.abs(np.diff(a)) / np.diff(t)
        bad = np.flatnonzero(implied > max_speed_dps * (1 + 1e-9))
        if bad.size:
            r = bad[0] + 1
            raise TrajectoryError(f"{path}: row {rows[r][0]}, column {cd + 1} ({cols[cd]}): moving {implied[r - 1]:g} "
                                  f"deg/s since the previous row, beyond the allowed {max_speed_dps:g} deg/s")
        vel = np.diff(a) / np.diff(t)                                                    # (T-1,)
        accel = np.abs(np.diff(vel)) / np.maximum(t[2:] - t[:-2], 1e-12) * 2.0         # (T-2,)
        bad = np.flatnonzero(accel > MAX_ACCEL_DPS2 * (1 + 1e-9))
        if bad.size:
            r = bad[0] + 2
            raise TrajectoryError(f"{path}: row {rows[r][0]}, column {cd + 1} ({cols[cd]}): accelerating "
                                  f"{accel[r - 2]:g} deg/s^2, beyond the allowed {MAX_ACCEL_DPS2:g} deg/s^2")


def _resample(t: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of (T, k) values onto a 100 ms grid starting at t[0]."""
    n = int(math.floor((t[-1] - t[0]) / PERIOD_S + 1e-9)) + 1
    grid = t[0] + np.arange(n) * PERIOD_S
    out = np.stack([np.interp(grid, t, values[:, k]) for k in range(values.shape[1])], axis=1)
    return np.round(grid, 10), out


def load_csv(path, angle_range_deg=None, max_speed_dps: float = 400.0, n_joints: int | None = None) -> Trajectory:
    """Load and validate a trajectory CSV; raise TrajectoryError(f"{path}: row R, column C: reason").

    `angle_range_deg` = (lo, hi) refuses angles outside it (use the env's range); `n_joints`, if
    given, refuses files with a different number of joints.
    """
    p = str(path)
    try:
        size = Path(path).stat().st_size
        if size > MAX_CSV_BYTES:
            raise TrajectoryError(f"{p}: row 1, column 1: the file is {size} bytes, more than the "
                                  f"{MAX_CSV_BYTES} a trajectory may have")
        text = Path(path).read_text(encoding="utf-8-sig")        # a leading BOM is dropped
    except (OSError, UnicodeDecodeError) as e:
        raise TrajectoryError(f"{p}: row 1, column 1: cannot read the file ({e}); a trajectory is UTF-8 text") from None
    if "\x00" in text:
        line = text[:text.index("\x00")].count("\n") + 1
        raise TrajectoryError(f"{p}: row {line}, column 1: a NUL byte: this is a binary file, not a CSV")
    header, header_row, rows, comments = _read_rows(p, text)
    cols, joints = _parse_header(p, header_row, header)
    if n_joints is not None and len(joints) != n_joints:
        kind = "missing" if len(joints) < n_joints else "extra"
        raise TrajectoryError(f"{p}: row {header_row}, column {len(cols)}: {kind} joint columns: the file has "
                              f"{len(joints)} joint(s) ({', '.join(j for j, _, _ in joints)}), the env has {n_joints}")
    if len(rows) < 2:
        raise TrajectoryError(f"{p}: row {header_row + 1}, column 1 (t_s): needs at least 2 data rows, has {len(rows)}")
    data = _parse_cells(p, cols, rows)
    _check_values(p, cols, joints, rows, data, angle_range_deg, max_speed_dps)
    t, values = data[:, 0], data[:, 1:]
    resampled = bool(np.any(np.abs(np.diff(t) - PERIOD_S) > _SPACING_TOL * PERIOD_S))
    if resampled:
        warnings.warn(f"{p}: rows are not {PERIOD_S * 1000:g} ms apart; resampled linearly to the "
                      f"{PERIOD_S * 1000:g} ms control period", stacklevel=2)
        t, values = _resample(t, values)
        if len(t) < 2:
            raise TrajectoryError(f"{p}: row {rows[-1][0]}, column 1 (t_s): shorter than two control periods")
    angle = values[:, [cd - 1 for _, cd, _ in joints]]                     # (T, n)
    vel = finite_difference_velocity(angle)                                 # (T, n)
    for k, (_, _, cv) in enumerate(joints):
        if cv is not None:
            vel[:, k] = values[:, cv - 1]
    name = Path(path).stem
    return Trajectory(name, np.ascontiguousarray(t), np.ascontiguousarray(angle), np.ascontiguousarray(vel),
                      tuple(j for j, _, _ in joints), p, resampled, "\n".join(comments))


def to_csv_text(traj: Trajectory, comment: str | None = None) -> str:
    """The CSV text of `traj` (with its comment lines), as `save_csv` writes it."""
    buf = io.StringIO()
    text = traj.comment if comment is None else comment
    for line in text.splitlines():
        buf.write(f"# {line}\n" if line else "#\n")
    w = csv.writer(buf, lineterminator="\n")
    header = ["t_s"]
    for j in traj.joints:
        header += [f"{j}_deg", f"{j}_dps"]
    w.writerow(header)
    for r in range(traj.n_steps):
        row = [f"{traj.t_s[r]:.3f}"]
        for k in range(traj.n_joints):
            row += [f"{traj.angle_deg[r, k]:.4f}", f"{traj.velocity_dps[r, k]:.4f}"]
        w.writerow(row)
    return buf.getvalue()


def save_csv(traj: Trajectory, path, comment: str | None = None) -> Path:
    """Write `traj` as a trajectory CSV (atomically), angle and velocity columns per joint."""
    return atomic_write_text(path, to_csv_text(traj, comment))


def clip_trajectory(traj: Trajectory, lo: float, hi: float) -> Trajectory:
    """Angles clipped into [lo, hi]; velocity re-derived (finite differences) where the clip changed it."""
    ang = np.clip(traj.angle_deg, lo, hi)                       # (T, n)
    changed = ang != traj.angle_deg
    if not changed.any():
        return traj
    near = changed.copy()
    near[1:] |= changed[:-1]                                    # the step after a clipped one changes too
    vel = np.where(near, finite_difference_velocity(ang), traj.velocity_dps)
    return Trajectory(traj.name, traj.t_s.copy(), ang, vel, traj.joints, traj.source + f" (clipped to {lo:g}..{hi:g} deg)",
                      traj.resampled, traj.comment)
