"""The emulate and ports commands, and rig-touching commands as real processes over a pty."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
from click.testing import CliRunner

from tracker_lite.cli import main
from tracker_lite.hw import protocol as P
from tracker_lite.hw.serial_link import SerialLink

SHORT_CSV = "t_s,mcp_deg\n" + "".join(f"{k / 10:.1f},{10 + 5 * np.sin(k / 5):.3f}\n" for k in range(21))


def _cli(*args, **kw):
    return subprocess.Popen([sys.executable, "-m", "tracker_lite.cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"}, **kw)


def test_ports_lists_by_id_first_or_explains(monkeypatch, tmp_path):
    import types
    import cli.rig_cmd as rig_cmd
    target = tmp_path / "ttyACM0"
    target.write_text("")
    link = tmp_path / "usb-Espressif_XX-if00"
    link.symlink_to(target)
    fake = [types.SimpleNamespace(device=str(target), description="USB JTAG", hwid="n/a"),
            types.SimpleNamespace(device="/dev/ttyS0", description="n/a", hwid="n/a")]
    monkeypatch.setattr(rig_cmd.glob, "glob", lambda pattern: [str(link)] if "by-id" in pattern else [])
    monkeypatch.setattr(rig_cmd.list_ports, "comports", lambda: fake)
    res = CliRunner().invoke(main, ["ports"], env={"TRACKER_LITE_PORT": str(tmp_path / "gone")})
    assert res.exit_code == 0
    assert res.stdout.splitlines() == [f"{link}\t-> {target} (stable name: use this)", "/dev/ttyS0\tserial device"]
    assert f"TRACKER_LITE_PORT={tmp_path / 'gone'} (does not exist now)" in res.stderr
    monkeypatch.setattr(rig_cmd.glob, "glob", lambda pattern: [])
    monkeypatch.setattr(rig_cmd.list_ports, "comports", lambda: [])
    res = CliRunner().invoke(main, ["ports"])
    assert res.exit_code == 0 and res.stdout == ""
    assert "no serial devices found" in res.stderr and "tracker-lite emulate" in res.stderr


def test_emulate_prints_the_path_and_play_runs_against_it(tmp_path):
    csv = tmp_path / "short.csv"
    csv.write_text(SHORT_CSV)
    emu = _cli("emulate", "--speed", "5", "--duration", "20", "--link", str(tmp_path / "rig"))
    try:
        path = emu.stdout.readline().strip()
        assert path.startswith("/dev/pts/") and os.path.realpath(tmp_path / "rig") == path
        res = CliRunner().invoke(main, ["play", str(csv), "--controller", "pid", "--run-dir", str(tmp_path / "run")],
                                 env={"TRACKER_LITE_PORT": str(tmp_path / "rig")})
        assert res.exit_code == 0, res.output
        assert "MSE" in res.output and "TELEM->CMD median" in res.stderr
    finally:
        emu.send_signal(signal.SIGINT)
        out, err = emu.communicate(timeout=30)
    assert emu.returncode == 0 and "emulator stopped" in err
    assert not os.path.lexists(tmp_path / "rig")


def test_play_on_a_busy_port_says_port_busy(emulators, tmp_path):
    emu = emulators()
    csv = tmp_path / "short.csv"
    csv.write_text(SHORT_CSV)
    with SerialLink(emu.path):
        res = CliRunner().invoke(main, ["play", str(csv), "--controller", "pid", "--port", emu.path,
                                        "--run-dir", str(tmp_path / "r")])
    assert res.exit_code != 0 and "port busy" in res.output and emu.path in res.output


def test_ctrl_c_during_play_vents_before_the_process_exits(emulators, tmp_path):
    emu = emulators(speed=1.0)
    play = _cli("play", "trajectories/slow.csv", "--controller", "pid", "--port", emu.path,
                "--run-dir", str(tmp_path / "run"))
    try:
        deadline = time.monotonic() + 30
        while sum(isinstance(m, P.Cmd) for _, _, m in emu.received) < 5 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert emu.snapshot()["armed"]
        play.send_signal(signal.SIGINT)
        play.communicate(timeout=30)
    finally:
        if play.poll() is None:
            play.kill()
            play.communicate()
    kinds = [type(m).__name__ for _, _, m in emu.received]
    assert "Vent" in kinds[kinds.index("Cmd"):]
    snap = emu.snapshot()
    assert not snap["armed"] and snap["faults"] & P.F_VENT_REQUESTED and play.returncode != 0


def test_sigterm_during_play_vents_too(emulators, tmp_path):
    emu = emulators(speed=1.0)
    play = _cli("play", "trajectories/slow.csv", "--controller", "pid", "--port", emu.path,
                "--run-dir", str(tmp_path / "run"))
    try:
        deadline = time.monotonic() + 30
        while sum(isinstance(m, P.Cmd) for _, _, m in emu.received) < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        play.send_signal(signal.SIGTERM)
        play.communicate(timeout=30)
    finally:
        if play.poll() is None:
            play.kill()
            play.communicate()
    snap = emu.snapshot()
    assert not snap["armed"] and snap["faults"] & P.F_VENT_REQUESTED
