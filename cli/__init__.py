"""Command-line interface (installed as `tracker_lite.cli`; the `tracker-lite` console script)."""
from .app import main

# Each module adds its commands to `main` when imported.
from . import bench_cmd, play_cmd, rig_cmd, train_cmd, tune_cmd, users_cmd  # noqa: F401,E402

__all__ = ["main"]
