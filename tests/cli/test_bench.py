"""`bench` prints a table: each measured figure beside its target, and whether it is met."""
from __future__ import annotations

import json
import platform

from click.testing import CliRunner

from tracker_lite.cli import main
from tracker_lite.config import make_config
from tracker_lite.run.budget import pi_budget


def test_bench_prints_each_figure_beside_its_target():
    res = CliRunner().invoke(main, ["bench", "--preset", "tiny", "--updates", "1"])
    assert res.exit_code == 0, res.output
    lines = res.stdout.splitlines()
    pi_rows = [f"learner updates per control step, {r['core']}" for r in pi_budget(0.1, make_config("tiny"))]
    assert len(pi_rows) == 3 or platform.machine() == "aarch64"
    assert "| figure | measured | target | met |" in lines
    rows = [ln for ln in lines if ln.startswith("| ") and not ln.startswith(("| figure", "|---"))]
    assert [r.split(" | ")[0][2:] for r in rows] == [
        "learner update (world model + actor-critic)", *pi_rows, "policy step (observation in, pressures out)",
        "simulator step, manip", "simulator step, finger", "peak memory (resident)"]
    for r in rows:
        cells = [c.strip() for c in r.strip("|").split("|")]
        assert len(cells) == 4 and cells[2][:2] in ("<=", ">=") and cells[3] in ("yes", "NO")
    assert "{" not in res.stdout                                  # no Python dict


def test_a_figure_over_its_target_is_marked_and_json_has_the_targets():
    from tracker_lite.cli.bench_cmd import bench_rows, bench_table
    cfg = make_config("default")
    res = {"model": {"preset": "default", "params": {"world_model": 1, "actor": 1, "critic": 1},
                     "sizes": {"deter": 64, "stoch": "8x8", "hidden": 64, "layers": 2, "batch": 16, "seq_len": 50,
                               "horizon": 50, "start_states": 64},
                     "wm_update_ms": 150.0, "ac_update_ms": 100.0, "update_ms": 250.0, "policy_step_ms": 12.0},
           "simulator": [{"preset": "manip", "step_ms_median": 20.0, "x_realtime": 5.0}], "peak_rss_mb": 100.0}
    met = {name.replace(platform.machine(), "here"): ok for name, _, _, ok in bench_rows(res, cfg)}
    pi = {k: met.pop(k) for k in list(met) if k.startswith("learner updates per control step")}
    assert pi == {"learner updates per control step, this machine (here)": False,     # 0.4 per 100 ms step
                  "learner updates per control step, Pi 4 core (scaled x7)": False,
                  "learner updates per control step, Pi 5 core (scaled x4)": False} or platform.machine() == "aarch64"
    assert "0.06 (1750 ms per update; waiting for it, a training takes 8.8x its real time)" in bench_table(res, cfg) \
        or platform.machine() == "aarch64"
    assert met == {"learner update (world model + actor-critic)": False,     # 250 ms > 200 ms at ratio 0.5
                   "policy step (observation in, pressures out)": False, "simulator step, manip": False,
                   "peak memory (resident)": True}
    assert bench_table(res, cfg).count("| NO |") == 3 + len(pi)
    out = CliRunner().invoke(main, ["bench", "--preset", "tiny", "--updates", "1", "--json"])
    d = json.loads(out.stdout)
    assert [r["core"] for r in d["pi_budget"]][:1] == [f"this machine ({platform.machine()})"]
    assert set(d["targets"]) >= {"policy step (observation in, pressures out)", "peak memory (resident)"}
