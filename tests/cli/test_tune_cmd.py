"""tune-pid on the simulator and over the emulator's pty: the relay procedure, its rig-time bound and a fault."""
import json

import numpy as np
import pytest
from click.testing import CliRunner

from tracker_lite.cli import main
from tracker_lite.config import make_config
from tracker_lite.hw.emulator import Emulator, make_plant

# Device time runs 4x faster than wall time. A CMD must answer a TELEM at most its ttl (250 ms device
# time) old, or the firmware refuses it and the host vents: 62 ms of wall time is margin enough for a
# loaded test machine, where 5x (50 ms) has cut a tuning short.
SPEED = 4.0


def _finger_emulator(**kw) -> Emulator:
    plant_cfg = make_config("finger", {"env.p_limit_kpa": 400.0})        # the plant passes what the firmware does
    # a device watchdog of 1 s, not 300 ms: at speed 4 that is 75 ms of wall time, which a host starved on a
    # busy CI box overran (the emulator's watchdog fires at 301 ms): a tuning test, not a scheduling one
    kw.setdefault("watchdog_ms", 1000)
    return Emulator(make_plant(plant_cfg.env, seed=0), speed=SPEED, seed=0, **kw)


def test_tune_pid_saves_gains(tmp_path):
    out = tmp_path / "tune"
    res = CliRunner().invoke(main, ["tune-pid", "--preset", "manip", "--budget-s", "5", "--max-evals", "2",
                                    "--run-dir", str(out)])
    assert res.exit_code == 0, res.output
    rec = json.loads((out / "pid_gains.json").read_text())
    assert {"gains", "zn_gains", "relay", "refine", "fitting"} <= set(rec) and rec["method"] == "sweep"
    assert json.loads(res.stdout)["kp"] == rec["gains"]["kp"]
    # the saved gains are what `--from-run` then uses
    res = CliRunner().invoke(main, ["eval", "--suite", "manip", "--only", "08_sine_slow", "--limit-steps", "20",
                                    "--run-dir", str(out), "--json", "--controller", "pid"])
    assert res.exit_code == 0, res.output
    assert (out / "eval-manip" / "results.json").is_file()


def test_sweep_is_refused_on_a_rig():
    res = CliRunner().invoke(main, ["tune-pid", "--method", "sweep", "--port", "/dev/null"])
    assert res.exit_code != 0 and "simulator only" in res.output


def test_relay_over_the_emulator_matches_the_simulator(tmp_path):
    """The same plant behind the pty and in-process: the same relay result and start gains, within noise."""
    args = ["tune-pid", "--preset", "finger", "--minutes", "0.75"]
    sim = CliRunner().invoke(main, args + ["--method", "relay", "--run-dir", str(tmp_path / "sim")])
    assert sim.exit_code == 0, sim.output
    with _finger_emulator() as emu:
        rig = CliRunner().invoke(main, args + ["--port", emu.path, "--run-dir", str(tmp_path / "rig")])
        assert rig.exit_code == 0, rig.output
        assert "method: relay test" in rig.output and "rig time" in rig.output, rig.output
        assert not emu.snapshot()["armed"]                                   # vented at the end
        top = max(max(p) for p in emu.cmd_pressures()) * 0.1
    a, b = (json.loads((tmp_path / d / "pid_gains.json").read_text()) for d in ("sim", "rig"))
    assert b["method"] == "relay" and b["complete"] and top <= 300.0     # never above the user's limit
    assert b["rig_s_used"] <= 45.0                                       # the rig-time bound
    # Over a pty a command that misses its period lands one period late (a loaded host): that delay shrinks
    # the relay's limit cycle, so the emulator's Ku may sit well above the in-process one; the feedforward
    # (static) does not depend on timing.
    assert b["feedforward"]["kff"] == pytest.approx(a["feedforward"]["kff"], rel=0.1)
    assert b["feedforward"]["ff_center_deg"] == pytest.approx(a["feedforward"]["ff_center_deg"], abs=1.0)
    for k in ("ku_kpa_per_deg", "tu_s"):
        assert b["relay"][k] == pytest.approx(a["relay"][k], rel=0.6), k


def test_tune_pid_over_the_emulator_fits_the_plant_and_ends_with_gains(tmp_path):
    """Over the pty: the search on the rig, the plant fit and the offline search with the rig vented, then the
    confirmation runs on the rig; the gains are saved and printed, the method and the rig time said."""
    out = tmp_path / "rig"
    with _finger_emulator() as emu:
        res = CliRunner().invoke(main, ["tune-pid", "--preset", "finger", "--port", emu.path, "--minutes", "2",
                                        "--fit-evals", "15", "--max-evals", "3", "--run-dir", str(out)])
        assert not emu.snapshot()["armed"]                                   # vented at the end
    assert res.exit_code == 0, res.output
    assert "plant fit: reading MSE" in res.output and "plant fit + offline search (fit" in res.output, res.output
    rec = json.loads((out / "pid_gains.json").read_text())
    fit = rec["plant_fit"]
    assert rec["complete"] and rec["rig_s_used"] <= 120.0 and fit["fit"]["evaluations"] <= 15
    assert 1 <= len(fit["candidate_runs"]) == len(fit["incumbent_runs"]) <= 3
    assert rec["search"] == fit["kept"] in ("plant fit + offline search", "rig search")
    kept = fit["offline"]["gains"] if rec["search"] != "rig search" else rec["gains"]
    assert json.loads(res.stdout)["kp"] == rec["gains"]["kp"] == kept["kp"]


def test_fault_mid_tuning_vents_and_keeps_the_gains_so_far(tmp_path):
    """The emulator goes silent during the refinement: the host vents, exits non-zero, keeps the gains."""
    out = tmp_path / "rig"
    with _finger_emulator(fault="silent", fault_after_s=52.0) as emu:
        res = CliRunner().invoke(main, ["tune-pid", "--preset", "finger", "--port", emu.path, "--run-dir", str(out)])
        snap = emu.snapshot()
    assert res.exit_code != 0
    assert "vented" in res.output and "best gains so far" in res.output and "What to try" in res.output, res.output
    assert not snap["armed"] and all(p == 0 for p in snap["applied"])
    rec = json.loads((out / "pid_gains.json").read_text())
    assert rec["method"] == "relay" and not rec["complete"] and rec["refine"]["stopped_by"].startswith("safe_state")
    assert rec["relay"]["ku_kpa_per_deg"] > 0 and rec["gains"]["kp"] > 0
    # ... and play uses them
    csv = tmp_path / "t.csv"
    csv.write_text("t_s,mcp_deg\n" + "".join(f"{0.1 * i:.1f},{20 + 5 * np.sin(0.3 * i):.3f}\n" for i in range(20)))
    res = CliRunner().invoke(main, ["play", str(csv), "--preset", "finger", "--controller", "pid", "--from-run",
                                    str(out), "--run-dir", str(tmp_path / "play")])
    assert res.exit_code == 0, res.output


def test_a_users_gains_are_what_play_and_eval_use(tmp_path, monkeypatch):
    monkeypatch.setenv("TRACKER_LITE_RUNS", str(tmp_path / "runs"))
    monkeypatch.setenv("TRACKER_LITE_CALIBRATION_DIR", str(tmp_path / "cal"))
    run = CliRunner().invoke
    assert run(main, ["calibrate", "--user", "ann", "--participant", "p2", "--yes"]).exit_code == 0
    ev = ["eval", "--suite", "finger", "--controller", "pid", "--user", "ann", "--limit-steps", "20", "--json"]
    before = run(main, ev)
    assert before.exit_code == 0 and "tuned for another plant, participant or fitting" in before.stderr
    # which gains, and the missing file named with the command that makes it
    assert "PID gains: the shipped fallback" in before.stderr, before.stderr
    assert "runs/ann/pid_gains.json does not exist" in before.stderr and "tune-pid --user ann --port" in before.stderr
    res = run(main, ["tune-pid", "--preset", "finger", "--user", "ann", "--method", "relay", "--minutes", "0.6"])
    assert res.exit_code == 0, res.output
    rec = json.loads((tmp_path / "runs" / "ann" / "pid_gains.json").read_text())
    assert rec["fitting"]["user"] == "ann" and rec["fitting"]["participant"] == "p2"
    after = run(main, ev)
    assert after.exit_code == 0 and "tuned for another" not in after.stderr
    assert "PID gains: tuned offline on the simulator for user ann (relay" in after.stderr, after.stderr
    assert "does not exist" not in after.stderr and "shipped fallback" not in after.stderr
    assert json.loads(after.stdout)["mean"] != json.loads(before.stdout)["mean"]     # other gains, same seeds


def test_gains_origin_says_rig_offline_or_shipped():
    from pathlib import Path

    from tracker_lite.cli.tune_cmd import gains_origin
    rig = {"method": "step-fopdt-simc", "tuned_on": "rig", "rig_s_used": 287.4, "fitting": {"user": "bo"}}
    assert gains_origin(rig, Path("runs/bo/pid_gains.json"), False).startswith(
        "tuned on the rig for user bo (step-fopdt-simc, 287 s of rig time")
    off = {"method": "sweep", "fitting": {"user": "", "participant": "pf12"}}
    assert gains_origin(off, Path("x.json"), False).startswith("tuned offline on the simulator for participant pf12")
    assert "stopped early" in gains_origin(dict(rig, complete=False), Path("x.json"), False)
    assert gains_origin(off, Path("s.json"), True).startswith("the shipped fallback gains (s.json)")
