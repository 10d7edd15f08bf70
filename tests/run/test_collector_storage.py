"""A full, read-only or forbidden disk while the threaded runtime collects on the simulator: collection pauses
vented, no step is lost.

(On a rig the run stops instead, since re-arming needs the operator: tests/hw/faults_data.py, row D5.)
"""
from __future__ import annotations

import errno
import os
import threading
import time

import pytest

import tracker_lite.files as files
from tracker_lite.config import PRESETS, make_config
from tracker_lite.files import load_npz
from tracker_lite.run.runtime import Runtime
from full_disk import FullDisk

PRESET = "tiny" if "tiny" in PRESETS else "debug"


@pytest.mark.parametrize("err", [errno.ENOSPC, errno.EACCES, errno.EPERM, errno.EROFS],
                         ids=["ENOSPC", "EACCES", "EPERM", "EROFS"])
def test_a_refusing_disk_pauses_collection_vented_and_loses_no_step(tmp_path, monkeypatch, err):
    cfg = make_config(PRESET, {"train.steps": "400", "train.prefill_steps": "400", "train.chunk_len": "16",
                               "env.episode_steps": "100", "train.eval_every": "0", "train.report_every_s": "60"})
    logs: list[str] = []
    disk = FullDisk(ok=2, err=err)
    rt = Runtime(cfg, tmp_path, speed=50.0, eval_limit_steps=10, log=logs.append)

    def frees_space():
        end = time.monotonic() + 30.0
        while "storage_vent" not in rt.shared.events and time.monotonic() < end:
            time.sleep(0.01)
        time.sleep(0.5)                          # collection stays paused meanwhile
        disk.full = False
    t = threading.Thread(target=frees_space, daemon=True)
    monkeypatch.setattr(files, "os", disk)
    t.start()
    summary = rt.run()
    t.join()
    assert disk.refused >= 1 and "storage_vent" in rt.shared.events
    assert summary["env_steps"] == cfg.train.steps and not summary.get("stopped_by")     # it went on
    assert not any("not written (" in ln for ln in logs), logs          # never dropped with only a log line
    assert any(f"({os.strerror(err)})" in ln and "Collection paused (vented)" in ln for ln in logs), logs
    assert any("Collection paused (vented)" in ln for ln in logs) and any("collection goes on" in ln for ln in logs)
    chunks = [load_npz(p) for p in sorted((tmp_path / "episodes").glob("*.npz"))]
    rows, firsts = sum(len(c["obs"]) for c in chunks), sum(int(c["is_first"].sum()) for c in chunks)
    assert rows - firsts == summary["env_steps"] and rt.writer.unwritten_steps == 0
    assert not list(tmp_path.rglob("*.tmp"))


def test_the_writer_holds_refused_chunks_in_order_and_says_what_it_could_not_write(tmp_path, monkeypatch):
    import numpy as np
    import tracker_lite.run.collector as collector
    from tracker_lite.run.replay import KEYS, Replay
    monkeypatch.setattr(collector, "STORAGE_RETRY_S", 0.05)
    monkeypatch.setattr(collector, "STORAGE_CLOSE_WAIT_S", 0.2)

    def chunk(n, v):
        return {k: (np.full((n, 2), v, np.float32) if k not in ("is_first", "is_last") else np.zeros(n, bool))
                for k in KEYS}
    disk = FullDisk(ok=1)
    monkeypatch.setattr(files, "os", disk)
    logs: list[str] = []
    w = collector.BackgroundWriter(Replay(tmp_path / "episodes"), logs.append)
    for v in range(3):
        w.add(chunk(5, v))
    end = time.monotonic() + 5.0
    while w.storage_error is None and time.monotonic() < end:
        time.sleep(0.01)
    assert w.storage_error is not None and w.chunks == 1 and w.held_steps == 10
    disk.full = False                                  # space again: the held chunks go out, in order
    while w.storage_error is not None and time.monotonic() < end:
        time.sleep(0.01)
    assert w.chunks == 3 and w.held_steps == 0
    assert [float(c["obs"][0, 0]) for c in w.replay.chunks] == [0.0, 1.0, 2.0]
    disk.full = True                                   # full again until the end: what is lost is said
    w.add(chunk(4, 3))
    w.close()
    assert w.unwritten_steps == 4 and any("4 steps (1 chunk(s)) could not be written" in ln for ln in logs), logs
    assert len(list((tmp_path / "episodes").glob("*.npz"))) == 3 and not list(tmp_path.rglob("*.tmp"))
