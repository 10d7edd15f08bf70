"""Honest endings over the emulator's pty: a run a safe state or Ctrl-C/SIGTERM cut short says so, keeps its data
and exits with its own status (cli/endings.py: 3 safe state, 130 interrupted; 1 errors, 2 usage)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from click.testing import CliRunner

from tracker_lite.cli.endings import EXIT_INTERRUPTED, EXIT_SAFE_STATE
from tracker_lite.cli import main
from tracker_lite.config import make_config
from tracker_lite.envs import make_env
from tracker_lite.hw import protocol as P
from tracker_lite.hw.emulator import Emulator, EnvPlant

CSV = "t_s,mcp_deg\n" + "".join(f"{k / 10:.1f},{10 + 5 * np.sin(k / 5):.3f}\n" for k in range(41))   # 40 steps


@pytest.fixture
def emulator():
    made = []

    def make(speed=5.0, **kw):
        if kw.get("fault") != "stall":                # the stall ending is the device's watchdog: keep its 300 ms
            kw.setdefault("watchdog_ms", 1500)      # else 300 ms of wall time at speed 5, not 60: endings, not scheduling
        emu = Emulator(EnvPlant(make_env(make_config("manip").env, 0), seed=0), speed=speed, seed=0, **kw).start()
        made.append(emu)
        return emu
    yield make
    for emu in made:
        emu.close()


def _play(emu, tmp_path, name="run"):
    csv = tmp_path / "short.csv"
    csv.write_text(CSV)
    return CliRunner().invoke(main, ["play", str(csv), "--controller", "pid", "--port", emu.path,
                                     "--run-dir", str(tmp_path / name)])


STOPS = {   # how the device goes wrong -> the safe state that ends the run
    "stall": (dict(fault="stall", fault_after_s=0.8), None, "fault"),
    "silent": (dict(fault="silent", fault_after_s=0.8), None, "telemetry_stopped"),
    "reset": (dict(fault="reset", fault_after_s=0.8), None, "device_reset"),
    "lost link": ({}, lambda e: e.vanish(), "link_down"),
    "paused": ({}, lambda e: (e.set_silent(True), e.set_reading(False)), "telemetry_stopped"),
}


@pytest.mark.parametrize("how", list(STOPS))
def test_play_stopped_by_a_safe_state_exits_3_and_says_so(emulator, tmp_path, how):
    kw, act, state = STOPS[how]
    emu = emulator(**kw)
    if act is not None:
        threading.Timer(0.3, act, (emu,)).start()
    res = _play(emu, tmp_path)
    assert res.exit_code == EXIT_SAFE_STATE, res.output
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    n = summary["steps_completed"]
    assert summary["stopped_by"] == state and 0 < n < 40 and summary["steps_planned"] == 40
    assert f"stopped by {state} after {n} of 40 steps" in res.stdout
    assert f"partial: {n} of 40 steps" in res.stdout and f"on the rig at {emu.path}" in res.stdout
    rows = [r for r in (tmp_path / "run" / "episode.csv").read_text().splitlines() if not r.startswith("#")]
    assert len(rows) == 1 + n + 1                                    # header, obs_0 .. obs_n


def test_a_complete_run_exits_0(emulator, tmp_path):
    res = _play(emulator(), tmp_path)
    assert res.exit_code == 0 and "stopped by" not in res.stdout and "partial" not in res.stdout, res.output
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["stopped_by"] is None


def test_eval_keeps_the_trajectories_finished_before_the_stop(emulator, tmp_path):
    emu = emulator(fault="silent", fault_after_s=2.4)      # trajectory 1: 0.7 s; settle 1 s; the stop in trajectory 2
    run = tmp_path / "pid-run"
    run.mkdir()
    res = CliRunner().invoke(main, ["eval", "--suite", "manip", "--controller", "pid", "--port", emu.path,
                                    "--limit-steps", "8", "--run-dir", str(run)])
    assert res.exit_code == EXIT_SAFE_STATE, res.output
    out = json.loads((run / "eval-manip" / "results.json").read_text())
    first, second = out["trajectories"][:2]
    assert len(out["trajectories"]) == 2 and first["stopped_by"] is None and first["steps_completed"] == 7
    assert second["stopped_by"] == "telemetry_stopped" and second["steps_completed"] < 7
    assert out["stopped_by"] == "telemetry_stopped" and out["trajectories_completed"] == 1
    assert out["mean"] == pytest.approx(first["mse"])                  # the mean is the complete trajectory's
    assert first["name"] in res.stdout and "partial" in res.stdout and "stopped by telemetry_stopped after 1 of" in res.stdout
    assert f"measured on the rig at {emu.path}" in res.stdout


def _cli(*args):
    return subprocess.Popen([sys.executable, "-m", "tracker_lite.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})


def _interrupt_after_cmds(emu, proc, sig, cmds=5):
    try:
        deadline = time.monotonic() + 30
        while sum(isinstance(m, P.Cmd) for _, _, m in emu.received) < cmds and time.monotonic() < deadline:
            time.sleep(0.02)
        assert emu.snapshot()["armed"]
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    kinds = [type(m).__name__ for _, _, m in emu.received]
    assert "Vent" in kinds[kinds.index("Cmd"):] and not emu.snapshot()["armed"]
    return proc.returncode, out, err


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_ctrl_c_or_sigterm_during_play_vents_writes_and_exits_130(emulator, tmp_path, sig):
    emu = emulator(speed=1.0)
    csv = tmp_path / "short.csv"
    csv.write_text(CSV)
    code, out, err = _interrupt_after_cmds(emu, _cli("play", str(csv), "--controller", "pid", "--port", emu.path,
                                                     "--run-dir", str(tmp_path / "run")), sig)
    assert code == EXIT_INTERRUPTED, err
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["stopped_by"] == "interrupted" and summary["steps_completed"] >= 4
    assert f"stopped by interrupted after {summary['steps_completed']} of 40 steps" in out
    assert "Aborted" not in err


def test_sigterm_during_eval_keeps_results(emulator, tmp_path):
    emu = emulator(speed=1.0)
    run = tmp_path / "pid-run"
    run.mkdir()
    code, out, err = _interrupt_after_cmds(emu, _cli("eval", "--suite", "manip", "--controller", "pid", "--port",
                                                     emu.path, "--limit-steps", "30", "--run-dir", str(run)),
                                           signal.SIGTERM)
    assert code == EXIT_INTERRUPTED, err
    res = json.loads((run / "eval-manip" / "results.json").read_text())
    assert res["stopped_by"] == "interrupted" and res["trajectories"][0]["steps_completed"] >= 4


def test_ctrl_c_during_calibrate_vents_and_keeps_the_steps(emulator, tmp_path):
    emu = emulator(speed=1.0)
    cal = tmp_path / "cal"
    proc = subprocess.Popen([sys.executable, "-m", "tracker_lite.cli", "calibrate", "--user", "bob", "--port", emu.path,
                             "--max-kpa", "100", "--yes"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OPENBLAS_NUM_THREADS": "1", "TRACKER_LITE_CALIBRATION_DIR": str(cal)})
    code, out, err = _interrupt_after_cmds(emu, proc, signal.SIGINT)
    assert code == EXIT_INTERRUPTED, err
    part = json.loads((cal / "bob.partial.json").read_text())
    assert part["stopped_by"] == "interrupted" and part["steps_completed"] >= 4 and not (cal / "bob.json").exists()
    assert f"stopped by interrupted after {part['steps_completed']} of {part['steps_planned']}" in out


def test_train_stopped_by_a_safe_state_exits_3_and_does_not_re_arm_to_evaluate(emulator, tmp_path):
    """The rig waits for the operator after a safe state: the final evaluation would open it and ARM it again."""
    emu = emulator(fault="reset", fault_after_s=5.0)
    res = CliRunner().invoke(main, ["train", "--preset", "tiny", "--port", emu.path, "--run-dir", str(tmp_path / "t")])
    assert res.exit_code == EXIT_SAFE_STATE, res.output
    summary = json.loads((tmp_path / "t" / "summary.json").read_text())
    assert summary["stopped_by"] == "device_reset" and 0 < summary["steps_completed"] < summary["steps_planned"]
    assert f"stopped by device_reset after {summary['steps_completed']} of {summary['steps_planned']} steps" in res.stdout
    assert "no evaluation: measured nowhere: the rig stopped in a safe state" in res.stdout
    assert sum(isinstance(m, P.Arm) for _, _, m in emu.received) == 1          # armed once, never again
