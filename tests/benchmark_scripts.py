"""Import a script of benchmarks/ (not package code) in a test, as the scripts import their neighbours."""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def load(name: str):
    """The module benchmarks/<name>.py; its folder is on sys.path while it imports (it uses its neighbours)."""
    sys.path.insert(0, str(BENCHMARKS))
    try:
        return importlib.import_module(name)
    finally:
        sys.path.pop(0)
