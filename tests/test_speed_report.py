"""benchmarks/speed.py's Pi budget: the lines it prints from two sides' measured update times."""
from __future__ import annotations

from types import SimpleNamespace

import benchmark_scripts


def _side(ms: float):
    return SimpleNamespace(rounds=[{"total": ms}, {"total": ms}])


def test_pi_budget_scales_the_quiet_core_only_against_9ae33cf():
    pi_budget = benchmark_scripts.load("speed").pi_budget
    against_anchor = "\n".join(pi_budget(_side(200.0), _side(100.0), "9ae33cf"))
    assert "9ae33cf, this run" in against_anchor and "today, quiet core (scaled)" in against_anchor
    # 88.7 ms on a quiet core, halved by this run's ratio: 44.35 ms; a Pi 4 core (1/7) at 10 Hz: 0.32 per step
    assert "44.3" in against_anchor and "0.32" in against_anchor
    other = "\n".join(pi_budget(_side(200.0), _side(100.0), "d148eb1"))
    assert "d148eb1, this run" in other and "9ae33cf" not in other and "quiet core" not in other
    # 100 ms measured: 10 updates/s, a Pi 4 core 1/7 of that at 10 Hz
    assert f"{1e3 / 100.0 / 7 / 10:.2f}" in other
