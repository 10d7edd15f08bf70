"""The wheel is self-contained: built, installed into a fresh venv, run from an empty folder.

The venv gets tracker-lite only from the wheel (--no-deps); numpy, click and pyserial come from this
test's own environment through a .pth line (a plain path: the editable install's finder there is
not activated), so the test needs no network and no second numpy install.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import click
import numpy
import pytest
import serial

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _run(cmd, cwd, env, timeout=600):
    p = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    print(f"$ {' '.join(str(c) for c in cmd)}  (exit {p.returncode})\n{p.stdout[-3000:]}{p.stderr[-1500:]}")
    return p


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(python, tracker-lite) of a fresh venv holding only the wheel built from this checkout."""
    tmp = tmp_path_factory.mktemp("wheel")
    env = dict(os.environ, PIP_DISABLE_PIP_VERSION_CHECK="1")
    # a copy of the checkout: setuptools builds in the source tree (build/), which stays clean this way
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(".git", ".venv", ".ci", "build", "dist", "runs",
                                                             "*.egg-info", "__pycache__", ".hypothesis"))
    build = _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp / "dist"), str(src)],
                 tmp, env)
    assert build.returncode == 0, build.stderr
    wheels = list((tmp / "dist").glob("tracker_lite-*.whl"))
    assert len(wheels) == 1, wheels
    vdir = tmp / "venv"
    venv.EnvBuilder(with_pip=False).create(vdir)
    py = vdir / "bin" / "python"
    site = Path(_run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                     tmp, env).stdout.strip())
    deps = sorted({str(Path(m.__file__).resolve().parents[1]) for m in (numpy, click, serial)})
    (site / "_tracker_lite_test_deps.pth").write_text("\n".join(deps) + "\n")
    inst = _run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", str(wheels[0])],
                tmp, env)
    assert inst.returncode == 0, inst.stderr
    return py, vdir / "bin" / "tracker-lite"


def _cli(installed, args, cwd):
    env = {k: v for k, v in os.environ.items() if not k.startswith("TRACKER_LITE_") and k != "PYTHONPATH"}
    env["OPENBLAS_NUM_THREADS"] = "1"
    return _run([str(installed[1]), *args], cwd, env)


def test_the_package_comes_from_the_wheel_with_its_data(installed, tmp_path):
    code = ("import tracker_lite, json; from tracker_lite import resources as r; "
            "from tracker_lite.task.suites import suite_files; "
            "print(json.dumps([tracker_lite.__file__, str(r.shipped_dir('trajectories')), str(r.example_profile()), "
            "str(r.pid_gains_file('manip')), len(suite_files('manip')), len(suite_files('finger'))]))")
    p = _run([str(installed[0]), "-c", code], tmp_path, {"PATH": os.environ.get("PATH", "")})
    assert p.returncode == 0, p.stderr
    import json
    pkg, traj, example, gains, n_manip, n_finger = json.loads(p.stdout)
    venv_dir = str(installed[0].parents[1])
    for f in (pkg, traj, example, gains):
        assert f.startswith(venv_dir), f            # inside the installed package, not this checkout
        assert Path(f).exists()
    assert (n_manip, n_finger) == (10, 4)
    license_files = list(installed[0].parents[1].glob("lib/python*/site-packages/tracker_lite-*.dist-info/**/LICENSE"))
    assert license_files and "MIT License" in license_files[0].read_text()


def test_train_eval_play_from_an_empty_folder(installed, tmp_path):
    # the final evaluation reads the shipped manip suite (the periodic ones would read it again)
    train = _cli(installed, ["train", "--preset", "tiny", "--steps", "300", "--set", "train.eval_every=0",
                             "--run-dir", "runs/t"], tmp_path)
    assert train.returncode == 0, train.stderr
    assert "mean +/- std" in train.stdout and (tmp_path / "runs" / "t" / "snapshot.npz").is_file()

    ev = _cli(installed, ["eval", "--suite", "manip", "--controller", "pid"], tmp_path)
    assert ev.returncode == 0, ev.stderr
    assert "09_sine_fast" in ev.stdout and "mean +/- std" in ev.stdout

    # the README's relative path, with no trajectories/ folder here: the shipped copy
    play = _cli(installed, ["play", "trajectories/slow.csv", "--controller", "pid", "--preset", "finger",
                            "--run-dir", "runs/p"], tmp_path)
    assert play.returncode == 0, play.stderr
    assert play.stdout.startswith("MSE ") and (tmp_path / "runs" / "p" / "episode.svg").is_file()
    assert not (tmp_path / "trajectories").exists()

    # a file of the same name in the working directory wins over the shipped one
    (tmp_path / "trajectories").mkdir()
    (tmp_path / "trajectories" / "slow.csv").write_text("t_s,mcp_deg\n0,10\n0.1,10\n0.2,10\n")
    mine = _cli(installed, ["play", "trajectories/slow.csv", "--controller", "pid", "--preset", "finger",
                            "--run-dir", "runs/q"], tmp_path)
    assert mine.returncode == 0, mine.stderr
    assert "(3 steps)" in mine.stderr
