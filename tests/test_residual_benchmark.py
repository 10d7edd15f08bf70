"""benchmarks/residual.py end to end on the tiny preset: docs/results.md's residual tables are its output."""
from __future__ import annotations

import json
import sys

import numpy as np

import benchmark_scripts
from tracker_lite.config import make_config
from tracker_lite.run.evaluate import TYPED, evaluate_suite
from tracker_lite.task.typed import TYPES


def test_residual_benchmark_scores_each_run_gated_and_ungated_beside_its_own_pid(tmp_path, monkeypatch, capsys):
    bench = benchmark_scripts.load("residual")
    out = tmp_path / "res"
    monkeypatch.setattr(sys, "argv", ["residual.py", "--preset", "manip+tiny", "--seeds", "0", "--steps", "600",
                                      "--out", str(out)])
    bench.main()
    printed = capsys.readouterr().out
    record = json.loads((out / "residual.json").read_text())
    cells = record["cells"]
    assert set(cells) == {"nominal s0", "nominal s0 ungated"}
    for cell in cells.values():
        assert set(cell["types"]) == set(TYPES)
        assert all(np.isfinite(v) and v > 0 for v in cell["types"].values())
    assert cells["nominal s0"]["selection"]["decision"] in ("pid", "gated", "residual")
    assert "manip+tiny" in record["command"] and record["command"] in printed
    # the PID column is the run's own base, the gains it trained on, scored on the same seed
    run = out / "nominal-s0"
    cfg = make_config("manip+tiny", {"env.participant": "nominal"})
    pid = evaluate_suite(cfg, "pid", TYPED, seed=bench.EVAL_SEED, controller_run_dir=run)
    row = next(line for line in printed.splitlines() if line.startswith("| nominal s0 |"))
    for kind in TYPES:
        assert f"/ {pid['types'][kind]:.3g} (" in row, kind
