"""Files that ship with tracker-lite: the trajectory suites, the PID gains, the example profile.

They are found through importlib.resources. In a wheel, setup.cfg maps the repository's top-level
`trajectories/` and `calibration/` folders into the package (tracker_lite/trajectories/,
tracker_lite/calibration/); in a checkout or an editable install they stay where they are, beside
the package, so the same names resolve there.

A path a user types (`tracker-lite play trajectories/slow.csv`) means the working directory first;
only when nothing is there does it fall back to the shipped copy, so the README's commands work
from any folder once the wheel is installed.
"""
from __future__ import annotations

from importlib import resources
from pathlib import Path

SHIPPED_DIRS = ("trajectories", "calibration")
EXAMPLE_PROFILE = "example.json"


def shipped_dir(name: str) -> Path:
    """The shipped folder `name` ("trajectories" or "calibration"): inside the installed package, else the checkout's."""
    if name not in SHIPPED_DIRS:
        raise ValueError(f"unknown shipped folder {name!r}: choose from {', '.join(SHIPPED_DIRS)}")
    inside = resources.files("tracker_lite") / name
    if inside.is_dir():
        return Path(str(inside))
    checkout = Path(str(resources.files("tracker_lite"))).resolve().parent / name
    if checkout.is_dir():
        return checkout
    raise FileNotFoundError(f"tracker-lite's {name}/ folder is missing (looked in {inside} and {checkout}); "
                            "reinstall tracker-lite")


def pid_gains_file(preset: str) -> Path:
    """The PID gains shipped for a simulator preset (made by `tracker-lite tune-pid --save-default`)."""
    return Path(str(resources.files("tracker_lite.control") / f"pid_gains_{preset}.json"))


def example_profile() -> Path:
    """The example calibration profile (a simulator calibration; the format is in calibration/README.md)."""
    return shipped_dir("calibration") / EXAMPLE_PROFILE


def user_path(path: str | Path, shipped: str = "trajectories") -> Path:
    """A path the user gave: as typed (relative to the working directory) if it exists, else the shipped copy.

    `trajectories/slow.csv`, `slow.csv` and `manip/08_sine_slow.csv` all find the shipped files when the
    working directory has no such file; anything else comes back as typed, for the caller's "not found".
    """
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    parts = p.parts[1:] if p.parts and p.parts[0] == shipped else p.parts
    if not parts or ".." in parts:
        return p
    try:
        candidate = shipped_dir(shipped).joinpath(*parts)
    except FileNotFoundError:
        return p
    return candidate if candidate.is_file() else p
