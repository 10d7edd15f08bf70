"""`tracker-lite emulate --firmware`: the C firmware's host build on a pty, and the host's commands against it."""
from __future__ import annotations

import os
import signal
import subprocess
import sys

import numpy as np
from click.testing import CliRunner

from tracker_lite.cli import main
from devices import require_firmware

SHORT_CSV = "t_s,mcp_deg\n" + "".join(f"{k / 10:.1f},{10 + 5 * np.sin(k / 5):.3f}\n" for k in range(21))


def test_play_runs_against_the_c_firmware(tmp_path):
    exe = require_firmware() / "fw_host"
    csv = tmp_path / "short.csv"
    csv.write_text(SHORT_CSV)
    emu = subprocess.Popen([sys.executable, "-m", "tracker_lite.cli", "emulate", "--firmware", str(exe), "--speed", "5",
                            "--duration", "20", "--link", str(tmp_path / "rig")], stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"})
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
    assert emu.returncode == 0 and "emulator stopped" in err, err
    assert not os.path.lexists(tmp_path / "rig")


def test_firmware_refuses_the_simulator_options(tmp_path):
    exe = tmp_path / "fw"
    exe.write_text("")
    res = CliRunner().invoke(main, ["emulate", "--firmware", str(exe), "--participant", "p2"])
    assert res.exit_code != 0 and "--participant" in res.output and "do not apply" in res.output


def test_a_program_that_is_not_the_host_build_is_named(tmp_path):
    exe = tmp_path / "fw"
    exe.write_text("#!/bin/sh\necho hello\n")
    exe.chmod(0o755)
    res = CliRunner().invoke(main, ["emulate", "--firmware", str(exe), "--duration", "1"])
    assert res.exit_code != 0 and "not the firmware's host build" in res.output


def test_the_package_never_loads_the_firmware():
    """tracker_lite and cli run the firmware only as a program named on the command line."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    found = []
    for top in ("tracker_lite", "cli"):
        for dirpath, _, files in os.walk(os.path.join(root, top)):
            for name in files:
                if name.endswith(".py"):
                    text = open(os.path.join(dirpath, name), encoding="utf-8").read()
                    found += [f"{name}: {w}" for w in ("libfwcore", "fw_step", "fwp_", "import firmware",
                                                       "from firmware", ".so\"") if w in text]
    assert not found, found
