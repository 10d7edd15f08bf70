"""Fixtures for tests over real pseudo-terminals: emulators that always close, and leak checks."""
from __future__ import annotations

import faulthandler
import os
import sys
import threading
import time

import pytest

from tracker_lite.config import make_config
from tracker_lite.hw.rig_env import open_rig_env

import devices
import hypothesis_profiles

# a hung test dumps its stacks and fails the run instead of blocking it; the limit grows with the
# hypothesis profile (test_wire_limit runs 10x the episodes under "thorough")
TEST_TIMEOUT_S = 30 * hypothesis_profiles.scale()
SPEED = 5.0


def _pty_fds() -> set[str]:
    out = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("/dev/pts/") or target == "/dev/ptmx":
            out.add(fd)
    return out


@pytest.fixture(autouse=True)
def no_leaks():
    """Each test must leave no emulator/reader threads and no pty file descriptors behind."""
    # to the terminal's stderr: pytest's captured one is lost when faulthandler ends the process
    out = hypothesis_profiles.REAL_STDERR if hypothesis_profiles.REAL_STDERR is not None else sys.stderr
    faulthandler.dump_traceback_later(TEST_TIMEOUT_S, exit=True, file=out)
    threads = set(threading.enumerate())
    fds = _pty_fds()
    yield
    faulthandler.cancel_dump_traceback_later()
    deadline = time.monotonic() + 2.0
    while True:
        extra = [t for t in threading.enumerate() if t not in threads and t.is_alive()]
        if not extra or time.monotonic() > deadline:
            break
        time.sleep(0.02)
    assert not extra, f"threads leaked: {extra}"
    leaked = _pty_fds() - fds
    assert not leaked, f"pty fds leaked: {leaked}"


def pytest_generate_tests(metafunc):
    """A module that sets DEVICES = devices.DEVICES runs each test using a device against the Python
    emulator and against the C firmware (firmware/); every other module against the emulator only.
    FW_DEVICES=c (or python) keeps one of them."""
    if "device" in metafunc.fixturenames:
        kinds = getattr(metafunc.module, "DEVICES", ("python",))
        only = os.environ.get("FW_DEVICES")               # e.g. FW_DEVICES=c: the C cases alone (.ci/run)
        metafunc.parametrize("device", [k for k in kinds if only is None or k in only.split(",")], indirect=True)


@pytest.fixture
def device(request):
    """The device under test, "python" or "c"; `emulators` and devices.Firmware make that one."""
    with devices.use_device(request.param):
        yield request.param


@pytest.fixture
def emulators(device):
    """Factory of started emulators of the device under test (ToyPlant unless given), closed at teardown."""
    made = []

    def make(plant=None, **kw):
        kw.setdefault("speed", SPEED)
        kw.setdefault("seed", 0)
        emu = devices.Emulator(plant, **kw).start()
        made.append(emu)
        return emu

    yield make
    for emu in made:
        emu.close()


@pytest.fixture
def cfg():
    return make_config()


@pytest.fixture
def rig(emulators, cfg):
    """(emulator, RigEnv) on a fresh pty; the env is closed at teardown."""
    logs: list[str] = []
    emu = emulators()
    env = open_rig_env(emu.path, cfg, log=logs.append)
    env.logs = logs
    yield emu, env
    env.close()
