"""Per-user calibration profiles: user names, the profile record, atomic save and validated load.

A profile is `calibration/<user>.json` (the folder is $TRACKER_LITE_CALIBRATION_DIR, default
./calibration). User names are plain identifiers, never paths: letters, digits, '-' and '_',
1..32 characters. Every field is checked on load and before save; a bad one is refused with
the field's name and the reason.

Angles in a profile are in the *calibration frame*: the sensor's reading minus the zero
offset measured at the time (`zero_offset_deg`). The resting angle is the anatomical reference:
after the glove is taken off and put on again, `finetune` re-measures the vented rest and sets
`zero_offset_deg = reading - rest_angle_deg`, so the user's trajectories and ranges still hold.
"""
from __future__ import annotations

import json
import math
import os
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from ..files import atomic_write_json

FORMAT = "tracker-lite-calibration"
VERSION = 1
NAME_RE = re.compile(r"[A-Za-z0-9_-]{1,32}")
MUSCLES = ("flexor", "extensor")
BAND_CROSS_TOL_DEG = 1.0      # a rest band's two sides may cross by reading noise; by more, the muscles are swapped


def ordered_band(lo: float, hi: float) -> tuple[float, float]:
    """A rest band's ends as low <= high: sides that crossed (noise) meet at their mean, a band of width 0."""
    lo, hi = float(lo), float(hi)
    if lo > hi:
        lo = hi = 0.5 * (lo + hi)
    return lo, hi


def band_text(lo: float, hi: float) -> str:
    """'low .. high deg (width w)' with low <= high and w >= 0."""
    lo, hi = ordered_band(lo, hi)
    return f"{lo:.2f} .. {hi:.2f} deg (width {hi - lo:.2f} deg)"
ANATOMICAL_RANGE_DEG = (-45.0, 100.0)   # MCP: hyperextension to about -45 deg, flexion to about 90-100 deg
MIN_RANGE_WIDTH_DEG = 5.0               # a calibration that moved the joint less than this measured nothing
MAX_ZERO_OFFSET_DEG = 30.0              # a larger sensor offset means a misplaced glove or sensor
CONFIG_MAX_KPA = 500.0                  # config.validate's ceiling of env.p_limit_kpa
MAX_PROFILE_BYTES = 2_000_000


class UserNameError(ValueError):
    """A user name is not a plain identifier."""


class ProfileError(ValueError):
    """A calibration profile is missing, unreadable or fails validation; the message names the field."""


def check_user_name(name: Any) -> str:
    """Return `name` if it is a plain identifier (letters, digits, '-', '_', 1..32 chars), else raise."""
    if not isinstance(name, str):
        raise UserNameError(f"user name must be text, got {type(name).__name__}")
    if not NAME_RE.fullmatch(name):
        shown = repr(name) if len(name) <= 40 else repr(name[:40]) + "..."
        why = ("is empty" if not name else "is longer than 32 characters" if len(name) > 32
               else "may only hold letters, digits, '-' and '_' (no dots, slashes, spaces or control characters)")
        raise UserNameError(f"user name {shown} {why}: choose a plain name such as alice or p1")
    return name


def calibration_dir() -> Path:
    """Where profiles live: $TRACKER_LITE_CALIBRATION_DIR, default ./calibration."""
    return Path(os.environ.get("TRACKER_LITE_CALIBRATION_DIR", "calibration"))


def inside(root: Path, name: str, suffix: str = "") -> Path:
    """`root/<name><suffix>` for a checked user name, verified to resolve inside `root`."""
    check_user_name(name)
    root_r = Path(root).resolve()
    path = (root_r / f"{name}{suffix}").resolve()
    if not path.is_relative_to(root_r) or path == root_r:
        raise UserNameError(f"user name {name!r} does not stay inside {root}")
    return path


def profile_path(name: str, root: Path | None = None) -> Path:
    """`calibration/<name>.json` for a checked name."""
    return inside(calibration_dir() if root is None else root, name, ".json")


def now_iso() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


@dataclass
class Profile:
    """One person's calibration. Angles in deg (calibration frame), pressures in kPa."""

    user: str
    created_at: str
    rig: dict                          # what it was made on: kind simulator|rig, preset, participant, port, ...
    rest_angle_deg: float              # vented resting angle
    zero_offset_deg: float             # reading - calibration-frame angle, as last measured
    reachable_range_deg: list          # [lo, hi] under actuation: extensor at its limit, flexor at its limit
    p_limit_kpa: list                  # per muscle (flexor, extensor), never above device_ceiling_kpa
    device_ceiling_kpa: float          # the device's (or simulator's) pressure ceiling when calibrated
    hysteresis_deg: list               # per muscle: widest gap between the up and down ramps
    measured: dict = field(default_factory=dict)   # ramps, rest readings, drift, stop limits
    history: list = field(default_factory=list)    # later zero-offset re-measurements (finetune)
    updated_at: str = ""
    joint: str = "mcp"
    rest_band_deg: list | None = None              # [lower, upper] vented rests approached from each side
    rest_uncertainty_deg: float | None = None      # standard error of the band's centre (the rest angle)
    rate_limit_kpa_s: float | None = None          # this user's commanded-pressure slew; None: config's
    format: str = FORMAT
    version: int = VERSION

    def to_dict(self) -> dict:
        d = asdict(self)
        for k in ("rest_band_deg", "rest_uncertainty_deg"):    # optional: absent when no band was measured
            if d[k] is None:
                del d[k]
        if d["rate_limit_kpa_s"] is None:              # optional: absent means the config's value
            del d["rate_limit_kpa_s"]
        return d

    @property
    def p_limit(self) -> float:
        """The one pressure limit the config carries: the smaller of the two muscles' limits."""
        return float(min(self.p_limit_kpa))


REQUIRED = ("user", "created_at", "rig", "rest_angle_deg", "zero_offset_deg", "reachable_range_deg",
            "p_limit_kpa", "device_ceiling_kpa", "hysteresis_deg", "measured", "format", "version")
OPTIONAL = ("history", "updated_at", "joint", "rest_band_deg", "rest_uncertainty_deg", "rate_limit_kpa_s")


def _num(where: str, key: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ProfileError(f"{where}: field {key!r} must be a number, got {v!r}")
    if not math.isfinite(v):
        raise ProfileError(f"{where}: field {key!r} is not finite ({v!r})")
    return float(v)


def _pair(where: str, key: str, v: Any) -> list[float]:
    if not isinstance(v, list) or len(v) != 2:
        raise ProfileError(f"{where}: field {key!r} must be a list of 2 numbers, got {v!r}")
    return [_num(where, f"{key}[{i}]", x) for i, x in enumerate(v)]


def _check_measured(where: str, m: Any) -> None:
    if not isinstance(m, dict):
        raise ProfileError(f"{where}: field 'measured' must be an object")
    for k, ramp in enumerate(m.get("ramps", [])):
        if not isinstance(ramp, dict):
            raise ProfileError(f"{where}: field 'measured.ramps[{k}]' must be an object")
        for branch in ("up", "down"):
            b = ramp.get(branch, {})
            cols = [b.get(c, []) for c in ("command_kpa", "pressure_kpa", "angle_deg")]
            if not all(isinstance(c, list) for c in cols) or len({len(c) for c in cols}) != 1:
                raise ProfileError(f"{where}: field 'measured.ramps[{k}].{branch}' needs equal-length lists "
                                   "command_kpa, pressure_kpa, angle_deg")
            for c, name in zip(cols, ("command_kpa", "pressure_kpa", "angle_deg")):
                for i, x in enumerate(c):
                    _num(where, f"measured.ramps[{k}].{branch}.{name}[{i}]", x)


def validate(d: Any, where: str = "profile", expect_user: str | None = None) -> Profile:
    """Check every field of a profile dict; return the Profile or raise ProfileError naming the field."""
    if not isinstance(d, dict):
        raise ProfileError(f"{where}: a profile must be a JSON object")
    missing = [k for k in REQUIRED if k not in d]
    if missing:
        raise ProfileError(f"{where}: missing field {missing[0]!r}" + (f" (and {missing[1:]})" if missing[1:] else "")
                           + "; recalibrate with `tracker-lite calibrate`")
    unknown = sorted(set(d) - set(REQUIRED) - set(OPTIONAL))
    if unknown:
        raise ProfileError(f"{where}: unknown field {unknown[0]!r} (fields are {', '.join(REQUIRED + OPTIONAL)})")
    if d["format"] != FORMAT:
        raise ProfileError(f"{where}: field 'format' must be {FORMAT!r}, got {d['format']!r}")
    if d["version"] != VERSION:
        raise ProfileError(f"{where}: field 'version' {d['version']!r} is not supported (expected {VERSION})")
    try:
        check_user_name(d["user"])
    except UserNameError as e:
        raise ProfileError(f"{where}: field 'user': {e}") from None
    if expect_user is not None and d["user"] != expect_user:
        raise ProfileError(f"{where}: field 'user' is {d['user']!r}, but the file belongs to {expect_user!r}")
    for key in ("created_at", "updated_at", "joint"):
        if key in d and not isinstance(d[key], str):
            raise ProfileError(f"{where}: field {key!r} must be text")
    if not d["created_at"]:
        raise ProfileError(f"{where}: field 'created_at' is empty")
    if not isinstance(d["rig"], dict) or d["rig"].get("kind") not in ("simulator", "rig"):
        raise ProfileError(f"{where}: field 'rig' must be an object with kind 'simulator' or 'rig'")
    ceiling = _num(where, "device_ceiling_kpa", d["device_ceiling_kpa"])
    if not 0 < ceiling:
        raise ProfileError(f"{where}: field 'device_ceiling_kpa' must be > 0, got {ceiling:g}")
    limits = _pair(where, "p_limit_kpa", d["p_limit_kpa"])
    for i, p in enumerate(limits):
        if not p > 0:
            raise ProfileError(f"{where}: field 'p_limit_kpa[{i}]' ({MUSCLES[i]}) = {p:g} kPa: a pressure limit must "
                               "be above 0 kPa; recalibrate with --max-kpa set to this person's limit")
        if p > min(ceiling, CONFIG_MAX_KPA):
            raise ProfileError(f"{where}: field 'p_limit_kpa[{i}]' ({MUSCLES[i]}) = {p:g} kPa is above the device "
                               f"ceiling {min(ceiling, CONFIG_MAX_KPA):g} kPa; recalibrate with a lower --max-kpa")
    lo, hi = _pair(where, "reachable_range_deg", d["reachable_range_deg"])
    a_lo, a_hi = ANATOMICAL_RANGE_DEG
    if not (a_lo <= lo and hi <= a_hi):
        raise ProfileError(f"{where}: field 'reachable_range_deg' [{lo:g}, {hi:g}] deg is outside the anatomical "
                           f"norms of the joint ({a_lo:g}..{a_hi:g} deg); check the sensor and recalibrate")
    if hi - lo < MIN_RANGE_WIDTH_DEG:
        raise ProfileError(f"{where}: field 'reachable_range_deg' [{lo:g}, {hi:g}] deg spans less than "
                           f"{MIN_RANGE_WIDTH_DEG:g} deg (lo must be below hi); are the muscles attached?")
    rest = _num(where, "rest_angle_deg", d["rest_angle_deg"])
    if not lo - 2.0 <= rest <= hi + 2.0:
        raise ProfileError(f"{where}: field 'rest_angle_deg' {rest:g} deg lies outside the reachable range "
                           f"[{lo:g}, {hi:g}] deg")
    off = _num(where, "zero_offset_deg", d["zero_offset_deg"])
    if abs(off) > MAX_ZERO_OFFSET_DEG:
        raise ProfileError(f"{where}: field 'zero_offset_deg' {off:g} deg is larger than {MAX_ZERO_OFFSET_DEG:g} deg: "
                           "re-seat the glove or sensor and recalibrate")
    for i, h in enumerate(_pair(where, "hysteresis_deg", d["hysteresis_deg"])):
        if h < 0:
            raise ProfileError(f"{where}: field 'hysteresis_deg[{i}]' must be >= 0, got {h:g}")
    if d.get("rest_band_deg") is not None:
        b_lo, b_hi = _pair(where, "rest_band_deg", d["rest_band_deg"])
        if b_lo > b_hi + BAND_CROSS_TOL_DEG:
            raise ProfileError(f"{where}: field 'rest_band_deg' [{b_lo:g}, {b_hi:g}]: the rest after an extensor pulse "
                               "lies more than 1 deg above the rest after a flexor pulse; check the muscles' order")
    if d.get("rest_uncertainty_deg") is not None and not _num(where, "rest_uncertainty_deg",
                                                              d["rest_uncertainty_deg"]) >= 0:
        raise ProfileError(f"{where}: field 'rest_uncertainty_deg' must be >= 0")
    if d.get("rate_limit_kpa_s") is not None and not 0 < _num(where, "rate_limit_kpa_s", d["rate_limit_kpa_s"]) <= 10000:
        raise ProfileError(f"{where}: field 'rate_limit_kpa_s' must be in (0, 10000] kPa/s")
    _check_measured(where, d["measured"])
    for key in ("rig", "measured", "history"):
        _all_finite(where, key, d.get(key))
    if not isinstance(d.get("history", []), list):
        raise ProfileError(f"{where}: field 'history' must be a list")
    kw = {k: d[k] for k in REQUIRED + OPTIONAL if k in d}
    return Profile(**kw)


def save_profile(profile: Profile, root: Path | None = None) -> Path:
    """Validate and write `calibration/<user>.json` atomically; returns the path."""
    d = profile.to_dict()
    validate(d, f"profile of {profile.user!r}")
    return atomic_write_json(profile_path(profile.user, root), d)


def load_profile(name: str, root: Path | None = None) -> Profile:
    """Read and validate `calibration/<name>.json`; raises UserNameError or ProfileError with the reason."""
    path = profile_path(name, root)
    if not path.is_file():
        raise ProfileError(f"no calibration profile for user {name!r} at {path}: run "
                           f"`tracker-lite calibrate --user {name}` first")
    if path.stat().st_size > MAX_PROFILE_BYTES:
        raise ProfileError(f"{path}: larger than {MAX_PROFILE_BYTES} bytes; not a calibration profile")
    try:
        d = json.loads(path.read_text(encoding="utf-8"))     # NaN / Infinity parse; validate() names the field
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ProfileError(f"{path}: not readable JSON ({e}); recalibrate with `tracker-lite calibrate --user {name}`") from e
    return validate(d, str(path), expect_user=name)


def _all_finite(where: str, key: str, v: Any) -> None:
    """Refuse a non-finite number anywhere below `key` (JSON output is written with allow_nan=False)."""
    if isinstance(v, float) and not math.isfinite(v):
        raise ProfileError(f"{where}: field {key!r} is not finite ({v!r})")
    if isinstance(v, dict):
        for k, x in v.items():
            _all_finite(where, f"{key}.{k}", x)
    elif isinstance(v, list):
        for i, x in enumerate(v):
            _all_finite(where, f"{key}[{i}]", x)
