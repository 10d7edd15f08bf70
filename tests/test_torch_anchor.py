"""benchmarks/torch_anchor.py's agreement check: the NumPy learner against PyTorch's autograd, float64.

Needs torch 2.13.0 CPU (`.ci/run` installs it as a test-only extra); without it these tests skip.
"""
from __future__ import annotations

import math
import sys

import pytest

pytest.importorskip("torch", reason="the PyTorch anchor needs torch: pip install torch==2.13.0 (.ci/run installs it)")

import benchmark_scripts  # noqa: E402

anchor = benchmark_scripts.load("torch_anchor")


@pytest.mark.parametrize("variant", list(anchor.VARIANTS))
def test_numpy_learner_agrees_with_pytorch_for_each_variant_of_the_imagination(variant):
    lines, fig = anchor.check("default", variant, warm=1)
    assert anchor.failures(fig) == [], "\n".join(lines)
    assert {"imagined returns", "actor loss", "critic loss", "WM loss"} <= set(fig)
    assert any(k.startswith("actor gradient") for k in fig) and any(k.startswith("critic gradient") for k in fig)


def test_check_fails_when_the_two_sides_imagine_different_rewards():
    _, fig = anchor.check("default", "decoded", warm=1, torch_variant="head")
    bad = anchor.failures(fig)
    names = {b.split(":")[0] for b in bad}
    assert {"imagined returns", "actor loss", "critic loss"} <= names
    assert not any(n.startswith("WM") for n in names)            # the world model does not see the source


def test_check_fails_when_only_one_side_runs_the_residual_controllers_pid():
    _, fig = anchor.check("default", "decoded", warm=1, torch_variant="tracker+pid")
    assert {"imagined returns", "actor loss"} <= {b.split(":")[0] for b in anchor.failures(fig)}


def test_failures_names_figures_above_tolerance_and_nan():
    fig = {"ok": 1e-15, "edge": anchor.TOLERANCE, "over": 2e-9, "nan": math.nan}
    assert [b.split(":")[0] for b in anchor.failures(fig)] == ["over", "nan"]


def test_script_exits_non_zero_on_a_disagreement(monkeypatch, capsys):
    monkeypatch.setattr(anchor, "check", lambda size, variant: (["x"], {"imagined returns": 0.5}))
    monkeypatch.setattr(sys, "argv", ["torch_anchor.py", "--sizes", "default", "--variants", "head", "--no-timing"])
    with pytest.raises(SystemExit) as e:
        anchor.main()
    assert e.value.code == 1
    assert "size default, head: imagined returns: 5.0e-01" in capsys.readouterr().err
