"""Fault-matrix rows of storage (D), learning (M) and input (I): see tests/hw/faults.py."""
from __future__ import annotations

ROWS: dict = {}
