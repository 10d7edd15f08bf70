"""Fault-matrix rows of storage (D), learning (M) and input (I); see tests/hw/faults.py for the Row record.

Each check works in its own temporary folder and asserts its row's promise: the error names the
file (or row, column, field), nothing already accepted is lost, and a learner fault never stops
acting. Rows that need a process to die or a disk to fill run a child Python process (SIGKILL
mid-write; RLIMIT_FSIZE makes the kernel refuse the write, as a full disk would).
"""
from __future__ import annotations

import contextlib
import errno
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from faults import AT, PERIOD_MS, Row, _assert_safe, drive, link_row
from full_disk import FullDisk
from tracker_lite.config import ConfigError, make_config
from tracker_lite.files import (DamagedFileError, StorageError, atomic_save_npz, atomic_write_bytes, load_npz,
                                manifest_path)
from tracker_lite.hw import protocol as P

CHILD_ENV = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}


@contextlib.contextmanager
def _tmp():
    with tempfile.TemporaryDirectory(prefix="tl-faults-") as d:
        yield Path(d)


def _rows(n: int, lookahead: int, seed: int = 0, first: bool = True) -> list[dict]:
    """`n` synthetic replay rows (replay.KEYS, the driver's dtypes) for a 1-joint, 2-muscle rig."""
    from tracker_lite.run.driver import step_row
    rng = np.random.default_rng(seed)
    return [step_row(rng.normal(size=4), rng.uniform(-1, 1, 2), rng.normal(), rng.normal(size=2),
                     rng.normal(size=2 * lookahead), rng.normal(size=2 * lookahead), first and k == 0, k == n - 1)
            for k in range(n)]


def _chunk(n: int, lookahead: int = 3, seed: int = 0) -> dict:
    rows = _rows(n, lookahead, seed)
    return {k: np.stack([r[k] for r in rows]) for k in rows[0]}


def _flip_byte(path: Path, where: float = 0.5) -> None:
    data = bytearray(path.read_bytes())
    data[int(len(data) * where)] ^= 0x10
    path.write_bytes(bytes(data))


def _child(code: str, *args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", code, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=CHILD_ENV, **kw)


# ----------------------------------------------------------------------------- storage rows (D)

KILL_MID_WRITE = """
import os, sys, time
import numpy as np
from tracker_lite import files
real = os.fsync
def stall(fd):
    print("written, not yet synced", flush=True)
    time.sleep(60)
os.fsync = stall
files.atomic_save_npz(sys.argv[1], {"obs": np.ones((500, 4), np.float32)})
"""


def row_d1() -> Row:
    from tracker_lite.run.replay import Replay
    with _tmp() as d:
        ep = d / "episodes"
        replay = Replay(ep)
        kept = [replay.add(_chunk(20, seed=s)).name for s in range(2)]
        proc = _child(KILL_MID_WRITE, str(ep / "half-written.npz"))
        try:
            assert proc.stdout.readline().startswith("written"), "the writer never got to its fsync"
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
        temps = [p.name for p in ep.iterdir() if p.name.endswith(".tmp")]
        assert temps and not (ep / "half-written.npz").exists()          # the kill left only a temp file
        again = Replay(ep)
        assert sorted(p.name for p in again.episodes_on_disk()) == sorted(kept) and not again.skipped
        assert again.steps == 40
    return Row("D1", "power loss (SIGKILL) between write and fsync/rename", "old files intact; the temp file is "
               "ignored by the loader (removed on --resume)", "-", None, None, "2 of 2 complete chunks, 40 rows",
               f"left behind: {temps[0]}")


def row_d2() -> list[Row]:
    from tracker_lite.run.replay import Replay
    from tracker_lite.run.session import open_run
    out = []
    with _tmp() as d:
        ep = d / "episodes"
        replay = Replay(ep)
        paths = [replay.add(_chunk(20, seed=s)) for s in range(3)]
        _flip_byte(paths[1], 0.3)
        paths[2].write_bytes(paths[2].read_bytes()[:300])                # truncated
        again = Replay(ep)
        assert again.steps == 20 and len(again.skipped) == 2
        assert paths[1].name in again.skipped[0] + again.skipped[1] and paths[2].name in " ".join(again.skipped)
        out.append(Row("D2", "bit-flipped / truncated replay chunk", "skipped with an error naming the file; "
                       "training goes on from the others", "-", None, None, "1 of 3 chunks (the 2 damaged skipped)",
                       again.skipped[0][:120]))
        cfg = make_config("tiny")
        logs: list[str] = []
        run = open_run(cfg, d / "run", 1, 2, log=logs.append)
        run.progress.env_steps = 100
        run.ckpts.save(run.agent, run.progress)
        first = {k: v.copy() for k, v in run.agent.snapshot().items()}
        run.progress.env_steps = 200
        newest = run.ckpts.save(run.agent, run.progress)
        _flip_byte(newest, 0.6)
        fresh = open_run(cfg, d / "run", 1, 2, log=logs.append, resume=True)
        assert fresh.progress.env_steps >= 100 and any("skipping damaged checkpoint ckpt-00000200" in ln for ln in logs)
        assert all(np.array_equal(v, first[k]) for k, v in fresh.agent.snapshot().items())
        out.append(Row("D2", "bit-flipped checkpoint", "skipped naming the file; the previous good checkpoint "
                       "restored", "-", None, None, "checkpoint of 100 env steps",
                       next(ln for ln in logs if "skipping damaged" in ln)[:120]))
    return out


def row_d3() -> Row:
    from tracker_lite.nn.io import load_params, save_params
    from tracker_lite.run.checkpoints import Checkpoints, Progress
    from tracker_lite.run.session import open_run
    with _tmp() as d:
        params = {"w": np.arange(6, dtype=np.float32).reshape(2, 3)}
        path = save_params(d / "p.npz", params)
        assert manifest_path(path).is_file()
        np.savez(path, **{"params/w": np.zeros((2, 3), np.float32), "meta/format": np.array(1)})   # edited behind its back
        try:
            load_params(path)
        except DamagedFileError as e:
            msg = str(e)
        else:
            raise AssertionError("a file that no longer matches its manifest was loaded")
        assert "does not match its manifest" in msg
        # a run whose checkpoints carry manifests: one without is treated as damaged
        logs: list[str] = []
        run = open_run(make_config("tiny"), d / "run", 1, 2, log=logs.append)
        for steps in (100, 200):
            run.progress.env_steps = steps
            newest = run.ckpts.save(run.agent, run.progress)
        manifest_path(newest).unlink()
        got = Checkpoints(d / "run", 3).restore_latest(run.agent, logs.append)
        assert isinstance(got, Progress) and got.env_steps == 100
        assert any("no manifest" in ln for ln in logs), logs
    return Row("D3", "manifest hash mismatch / missing manifest", "treated as damaged (E naming the file), not "
               "loaded; the previous checkpoint used", "-", None, None, "previous checkpoint", msg[-110:])


def row_d4() -> Row:
    from tracker_lite.run.replay import Replay
    with _tmp() as d:
        ep = d / "episodes"
        Replay(ep).add(_chunk(10))
        marker = d / "code-ran"

        class Payload:
            def __reduce__(self):
                return (Path.touch, (marker,))

        obj = np.empty(1, dtype=object)
        obj[0] = Payload()
        np.savez(ep / "planted.npz", obs=obj)
        try:
            load_npz(ep / "planted.npz")
        except DamagedFileError as e:
            msg = str(e)
        else:
            raise AssertionError("a pickled file was loaded")
        again = Replay(ep)
        assert "pickled" in msg and not marker.exists() and again.steps == 10
        assert any("planted.npz" in s for s in again.skipped)
    return Row("D4", "pickled / object-array file planted", "refused (E: pickled object), no code ran", "-", None,
               None, "the genuine chunk (10 rows)", msg[-100:])


DISK_FULL = """
import resource, signal, sys
import numpy as np
from pathlib import Path
from tracker_lite.files import StorageError, atomic_write_bytes
from tracker_lite.nn.io import save_params
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)          # the kernel then fails the write with EFBIG
resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))
d = Path(sys.argv[1])
for what, write in (("replay", lambda: atomic_write_bytes(d / "chunk.npz", b"x" * 1_000_000)),
                    ("checkpoint", lambda: save_params(d / "ckpt.npz", {"w": np.ones(100_000, np.float32)}))):
    try:
        write()
    except StorageError as e:
        print(what, "StorageError:", e.strerror, flush=True)
print("ended cleanly", flush=True)
"""


def _d5_writers() -> Row:
    from tracker_lite.nn.io import load_params, save_params
    with _tmp() as d:
        atomic_write_bytes(d / "chunk.npz", b"old chunk")
        save_params(d / "ckpt.npz", {"w": np.ones(10, np.float32)})
        proc = _child(DISK_FULL, str(d))
        out, _ = proc.communicate(timeout=60)
        lines = out.splitlines()
        assert proc.returncode == 0 and lines[-1] == "ended cleanly", out
        errs = [ln for ln in lines if "StorageError" in ln]
        assert len(errs) == 2 and all("previous copy is kept" in ln for ln in errs), out
        assert (d / "chunk.npz").read_bytes() == b"old chunk"
        assert np.array_equal(load_params(d / "ckpt.npz")[0]["w"], np.ones(10, np.float32))
        assert not [p for p in d.iterdir() if p.name.endswith(".tmp")]
    return Row("D5", "disk full while writing replay and a checkpoint", "E 'storage: ...', no partial file, the "
               "previous copies kept; the writer ends cleanly", "-", None, None, "old chunk and old checkpoint",
               errs[0].split("StorageError: ", 1)[1][:110])


STORAGE_SAYS = {errno.ENOSPC: "the disk is full", errno.EACCES: "permission denied",
                errno.EPERM: "the operation is not permitted", errno.EROFS: "the file system is read-only"}


def _d5_collection(err: int = errno.ENOSPC, frees: bool = True) -> Row:
    """The threaded runtime collecting on an emulated rig over a pty; the disk refuses chunk writes with `err`.

    With `frees` the operator frees the disk once collection stopped and every held chunk is written; without,
    the run ends with the chunks still refused and `unwritten_steps` counts exactly the steps not on disk."""
    import tracker_lite.files as files
    import tracker_lite.run.collector as collector
    from tracker_lite.hw.emulator import Emulator, ToyPlant
    from tracker_lite.run.runtime import Runtime
    cfg = make_config("tiny", {"train.steps": 2000, "train.prefill_steps": 2000, "train.chunk_len": 16,
                               "env.episode_steps": 100, "train.eval_every": 0, "train.report_every_s": 60})
    logs: list[str] = []
    emu = Emulator(ToyPlant(), speed=2.0, seed=0).start()     # the watchdog is 150 ms of wall time: a busy
    disk = FullDisk(ok=2, clock=emu.now_ms, err=err)                        # test machine does not trip it
    real_os, real_wait = files.os, collector.STORAGE_CLOSE_WAIT_S
    try:
        with _tmp() as d:
            rt = Runtime(cfg, d / "run", port=emu.path, minutes=0.5, log=logs.append)

            def operator():                              # frees space once collection has stopped
                end = time.monotonic() + 30.0
                while "storage_vent" not in rt.shared.events and time.monotonic() < end:
                    time.sleep(0.01)
                time.sleep(0.2)
                disk.full = not frees
            frees_t = threading.Thread(target=operator, daemon=True)
            files.os = disk
            collector.STORAGE_CLOSE_WAIT_S = real_wait if frees else 0.3
            try:
                frees_t.start()
                summary = rt.run()
            finally:
                files.os, collector.STORAGE_CLOSE_WAIT_S = real_os, real_wait
                disk.full = False
                frees_t.join()
            vents = emu.vents_after(disk.refused_at_ms) if disk.refused_at_ms is not None else []
            snap = emu.snapshot()
            ep = d / "run" / "episodes"
            chunks = [load_npz(f) for f in sorted(ep.glob("*.npz"))]
            temps = [f.name for f in (d / "run").rglob("*.tmp")]
    finally:
        emu.close()
    name = errno.errorcode[err]
    assert disk.refused_at_ms is not None and disk.refused >= 1, "the disk never refused a write"
    assert summary.get("stopped_by") == "storage", (name, summary.get("stopped_by"))
    said = next(ln for ln in logs if ln.startswith("collector: storage"))
    assert STORAGE_SAYS[err] in said and "muscles vented" in said, said
    assert not any("not written (" in ln for ln in logs), logs           # no chunk dropped with a log line
    assert vents and vents[0][1] == "host VENT" and not snap["armed"], vents
    rows = sum(len(c["obs"]) for c in chunks)
    firsts = sum(int(c["is_first"].sum()) for c in chunks)
    on_disk = rows - firsts
    assert not temps, temps
    if frees:                                                            # every step collected reached the disk
        assert on_disk == summary["env_steps"] and rt.writer.unwritten_steps == 0, (rows, firsts, summary)
        assert any("every held chunk is written" in ln for ln in logs), logs[-5:]
        kept = f"{len(chunks)} chunks, all {summary['env_steps']} steps"
    else:                                                                # what is lost is counted, exactly
        held_firsts = sum(int(c["is_first"].sum()) for c in list(rt.writer._held))     # rows, not transitions
        assert rt.writer.unwritten_steps > 0, rt.writer.unwritten_steps
        assert on_disk + rt.writer.unwritten_steps - held_firsts == summary["env_steps"], \
            (on_disk, rt.writer.unwritten_steps, held_firsts, summary["env_steps"])
        assert any(f"{rt.writer.unwritten_steps} steps (" in ln and "could not be written" in ln for ln in logs), logs
        kept = f"{on_disk} steps on disk, {rt.writer.unwritten_steps} counted as unwritten"
    r = Row("D5", f"disk refuses writes ({name}) while collecting on the rig", f"E 'storage: {STORAGE_SAYS[err]}', "
            "collection stopped in S (host VENT), " + ("refused chunks held and written once the disk took them"
                                                       if frees else "the chunks never written counted"),
            vents[0][1], float(vents[0][0] - disk.refused_at_ms), 2 * PERIOD_MS, kept, said[len("collector: "):][:110])
    r.check_bound()
    return r


def row_d5() -> list[Row]:
    # on the rig: the disk full (freed again) and writing forbidden (never freed: what is lost is counted); every
    # errno of STORAGE_SAYS on the simulator and the writer in tests/run/test_collector_storage.py
    return [_d5_writers(), _d5_collection(errno.ENOSPC), _d5_collection(errno.EACCES, frees=False)]


def row_d6() -> Row:
    """Two profiles, one fault each: a NaN pressure limit, a range beyond the anatomical norms. Each is refused
    naming its own field, and play --user on the rig never reaches ARM."""
    from click.testing import CliRunner
    from tracker_lite.cli import main
    from tracker_lite.hw.emulator import Emulator, ToyPlant
    from tracker_lite.users.profile import FORMAT, VERSION
    lines = []
    for bad, field_says in (({"p_limit_kpa": [300.0, float("nan")]}, "'p_limit_kpa[1]'"),
                            ({"reachable_range_deg": [-20.0, 140.0]}, "'reachable_range_deg' [-20, 140] deg is outside "
                                                                      "the anatomical norms")):
        with _tmp() as d:
            cal = d / "calibration"
            cal.mkdir()
            ramp = {"command_kpa": [0.0, 300.0], "pressure_kpa": [0.1, 299.5], "angle_deg": [20.0, 45.0]}
            prof = {"format": FORMAT, "version": VERSION, "user": "bob", "created_at": "2026-12-13T08:00:00Z",
                    "rig": {"kind": "rig", "port": "x"}, "rest_angle_deg": 20.0, "zero_offset_deg": 0.5,
                    "reachable_range_deg": [-20.0, 45.0], "p_limit_kpa": [300.0, 300.0],
                    "device_ceiling_kpa": 400.0, "hysteresis_deg": [5.0, 6.0],
                    "measured": {"ramps": [{"muscle": "flexor", "up": ramp, "down": ramp}]}, "history": [], **bad}
            (cal / "bob.json").write_text(json.dumps(prof))
            csv = d / "t.csv"
            csv.write_text("t_s,mcp_deg\n" + "".join(f"{k / 10:.1f},10\n" for k in range(20)))
            emu = Emulator(ToyPlant(), speed=5.0, seed=0).start()
            try:
                res = CliRunner().invoke(main, ["play", str(csv), "--controller", "pid", "--user", "bob",
                                                "--run-dir", str(d / "run")],
                                         env={"TRACKER_LITE_PORT": emu.path, "TRACKER_LITE_CALIBRATION_DIR": str(cal),
                                              "TRACKER_LITE_RUNS": str(d / "runs")})
                time.sleep(0.05)
                armed = any(isinstance(m, P.Arm) for _, _, m in emu.received)
            finally:
                emu.close()
        text = (res.output or "") + (getattr(res, "stderr", "") or "")
        assert res.exit_code == 1 and not armed, (res.exit_code, text)
        line = next(ln for ln in text.splitlines() if ln.startswith("Error"))
        assert "bob.json" in line and field_says in line, (field_says, line)
        lines.append(line)
    return Row("D6", "calibration profile fails validation (NaN limit; range beyond the norms)", "each refused "
               "naming its field; the user cannot ARM (no ARM reached the rig)", "- (never armed)", None, None, "-",
               lines[0][-110:])


# ----------------------------------------------------------------------------- learning rows (M)

def _learner(d: Path):
    from tracker_lite.run.learner import LearnerCore
    from tracker_lite.run.replay import ChunkWriter
    from tracker_lite.run.session import open_run
    cfg = make_config("tiny", {"train.pretrain_updates": 0})
    logs: list[str] = []
    run = open_run(cfg, d / "run", 1, 2, log=logs.append)
    writer = ChunkWriter(run.replay, cfg.train.chunk_len)
    for row in _rows(3 * cfg.train.seq_len, cfg.task.lookahead):
        writer.add(row)
    writer.flush()
    return run, LearnerCore(run), logs


def _finite_agent(agent) -> bool:
    return all(np.all(np.isfinite(v)) for v in agent.snapshot().values())


def row_m1() -> Row:
    with _tmp() as d:
        run, core, logs = _learner(d)
        for _ in range(2):
            core.update(0)
        core.checkpoint(0, 0)                                      # the last verified state
        good = {k: v.copy() for k, v in run.agent.snapshot().items()}
        real = run.replay.sample

        def poisoned(batch, seq_len, rng=None):
            b = real(batch, seq_len, rng)
            b["obs"] = b["obs"].copy()
            b["obs"][0, 3, 0] = np.nan                             # one NaN in the batch -> NaN loss and grads
            return b
        run.replay.sample = poisoned
        metrics = [core.update(0) for _ in range(3)]                 # 3 bad in a row pause learning
        assert _finite_agent(run.agent) and all(np.array_equal(v, good[k]) for k, v in run.agent.snapshot().items())
        assert metrics[0]["guard/bad_updates"] == 1 and metrics[0]["guard/rollbacks"] == 1
        assert core.guard.paused and core.due(10**6) == 0
        said = [ln for ln in logs if ln.startswith("learner:")]
        assert "non-finite" in said[0] or "not finite" in said[0], said
    return Row("M1", "NaN in a batch -> NaN loss and gradients", "update skipped (rolled back to the last verified "
               "state), counted; 3 in a row -> learning paused; the rig is never vented for it", "-",
               None, None, "weights of the last checkpoint", said[0][:110])


def row_m2() -> Row:
    """The learning rate x 1000: rolled back to the last verified checkpoint at each bad update, said, and after 3
    bad ones among the last 10 learning is paused (no update due however many steps come)."""
    import tracker_lite.run.learner as learner
    with _tmp() as d:
        run, core, logs = _learner(d)
        for _ in range(12):
            core.update(0)
        core.checkpoint(0, 0)
        good = {k: v.copy() for k, v in run.agent.snapshot().items()}
        real = learner.lr_scale
        learner.lr_scale = lambda tc, steps: 1000.0 * real(tc, steps)      # the learning rate x 1000
        try:
            first = None
            for n in range(1, 41):
                m = core.update(0)
                if m["guard/bad_updates"] and first is None:
                    first = n
                if core.guard.paused:
                    break
        finally:
            learner.lr_scale = real
        assert first is not None and m["guard/bad_updates"] == 3 and m["guard/rollbacks"] == 3, m
        assert core.guard.paused and m["guard/paused"] == 1, m                  # learning paused ...
        assert core.due(10 ** 6) == 0                                          # ... however many steps come
        assert all(np.array_equal(v, good[k]) for k, v in run.agent.snapshot().items())
        said = next(ln for ln in logs if ln.startswith("learner: bad update"))
        assert "rolled back to the last verified state" in said, said
        paused = next(ln for ln in logs if "learning paused" in ln)
        assert paused.startswith("learner: 3 bad updates ") and "learning paused" in paused, paused
    return Row("M2", "diverging loss (learning rate x 1000)", f"caught at the {first}th update; rolled back to the "
               f"last verified checkpoint each time; after 3 of the last 10 learning paused (no update due), said", "-",
               None, None, "weights of the last checkpoint", paused[:110])


def row_m3() -> Row:
    d = drive(policy=lambda k, obs: np.array([np.nan, 20.0]) if k == AT else np.array([100.0, 20.0]), speed=1.0)
    _assert_safe(d, "non_finite_action", "non-finite", by=("host VENT",))
    assert all(np.isfinite(m.pressure).all() for m in d.sent if isinstance(m, P.Cmd))
    assert sum(isinstance(m, P.Cmd) for m in d.sent) == AT                  # the NaN step sent nothing
    return link_row("M3", "actor outputs NaN", d, PERIOD_MS, "S: non_finite_action; nothing sent for that step")


def row_m4() -> Row:
    from tracker_lite.run.replay import ChunkWriter, Replay
    with _tmp() as d:
        replay = Replay(d / "episodes")
        writer = ChunkWriter(replay, 100)
        rows = _rows(10, 3)
        rows[5] = {**rows[5], "obs": np.full(4, np.nan, np.float32)}
        for r in rows:
            writer.add(r)
        writer.flush()
        assert writer.dropped_rows == 1 and replay.steps == 9 and len(replay.chunks) == 2
        assert bool(replay.chunks[1]["is_first"][0]) and all(np.isfinite(c["obs"]).all() for c in replay.chunks)
    return Row("M4", "non-finite observation into replay", "the row dropped and counted (1); the rows around it "
               "kept, the next one starts a new sequence", "-", None, None, "9 of 10 rows", "")


def row_m5() -> Row:
    from tracker_lite.nn import io as nn_io
    with _tmp() as d:
        path = d / "ckpt.npz"
        nn_io.save_params(path, {"w": np.ones(8, np.float32)})
        real = nn_io.load_npz

        def storage_lies(p, expected=None):                         # the disk hands back other bytes
            out = real(p, expected)
            out["params/w"] = out["params/w"] + 1
            return out
        nn_io.load_npz = storage_lies
        try:
            nn_io.save_params(path, {"w": np.full(8, 2.0, np.float32)})
        except DamagedFileError as e:
            msg = str(e)
        else:
            raise AssertionError("a checkpoint that did not read back was promoted")
        finally:
            nn_io.load_npz = real
        assert np.array_equal(nn_io.load_params(path)[0]["w"], np.ones(8, np.float32))
        assert not [p for p in d.iterdir() if p.name.endswith(".tmp")] and "previous checkpoint is kept" in msg
    return Row("M5", "checkpoint fails verification on reload", "not promoted; the previous good checkpoint kept",
               "-", None, None, "previous checkpoint", msg[-100:])


# ----------------------------------------------------------------------------- input rows (I)

def _csv_error(text: str | bytes, **kw) -> str:
    from tracker_lite.task.trajectory import TrajectoryError, load_csv
    with _tmp() as d:
        p = d / "t.csv"
        p.write_bytes(text if isinstance(text, bytes) else text.encode("utf-8"))
        try:
            load_csv(p, **kw)
        except TrajectoryError as e:
            return str(e)
    raise AssertionError(f"accepted: {text[:60]!r}")


def row_i1() -> Row:
    msgs = [_csv_error("time,mcp_deg\n0,1\n0.1,1\n"), _csv_error("t_s,mcp_deg,mcp_deg\n0,1,1\n0.1,1,1\n"),
            _csv_error("t_s,mcp_deg,foo\n0,1,2\n0.1,1,2\n"), _csv_error("t_s\n0\n0.1\n")]
    for m, word in zip(msgs, ("missing column t_s", "duplicate", "extra column", "missing column <joint>_deg")):
        assert word in m and "row 1" in m, m
    return Row("I1", "CSV wrong / missing / extra / duplicate columns", "E naming row, column, expected vs found",
               "-", None, None, "-", msgs[1][-100:])


def row_i2() -> Row:
    msgs = []
    for cell in ("nan", "inf", "1e309", "1_000", "\uff14\uff12", ""):
        m = _csv_error(f"t_s,mcp_deg\n0,1\n0.1,{cell}\n0.2,1\n")
        assert "row 3, column 2 (mcp_deg)" in m, m
        msgs.append(m.split(": ", 2)[-1])
    return Row("I2", "CSV 'nan', 'inf', '1e309', '1_000', full-width digits, empty cell", "E with row and column; "
               "the file rejected", "-", None, None, "-", " / ".join(msgs)[:110])


def row_i3() -> Row:
    m = _csv_error("t_s,mcp_deg\n0,1\n0.1,55\n", angle_range_deg=(0.0, 40.0))
    assert "row 3" in m and "55" in m and "[0, 40]" in m, m
    return Row("I3", "CSV angle outside the user's range", "E with row, value, limit", "-", None, None, "-", m[-90:])


def row_i4() -> Row:
    msgs = [_csv_error("t_s,mcp_deg\n0,0\n0.1,50\n"),                                  # 500 deg/s
            _csv_error("t_s,mcp_deg\n0,0\n0.1,0\n0.2,30\n0.3,0\n"),                    # +300 -> -300 deg/s
            _csv_error("t_s,mcp_deg\n0,0\n0.2,1\n0.1,1\n"), _csv_error("t_s,mcp_deg\n0,0\n0.1,1\n0.1,1\n")]
    for m, word in zip(msgs, ("deg/s since the previous row", "deg/s^2", "not strictly increasing",
                              "not strictly increasing")):
        assert word in m and "row " in m, m
    return Row("I4", "CSV too fast (speed, acceleration), time not increasing or duplicated", "E with row and the "
               "computed figure vs its limit", "-", None, None, "-", msgs[1][-100:])


def row_i5() -> Row:
    from tracker_lite.task.trajectory import MAX_CSV_BYTES, load_csv
    with _tmp() as d:
        huge = d / "huge.csv"
        with open(huge, "wb") as f:
            f.truncate(MAX_CSV_BYTES + 1)                                          # sparse: costs no disk
        from tracker_lite.task.trajectory import TrajectoryError
        try:
            load_csv(huge)
        except TrajectoryError as e:
            big = str(e)
        else:
            raise AssertionError("a huge file was read")
        bom = d / "bom.csv"
        bom.write_bytes(b"\xef\xbb\xbft_s,mcp_deg\n0,1\n0.1,1\n")
        assert load_csv(bom).n_steps == 2                                          # a BOM is handled
    binary = _csv_error(b"t_s,mcp_deg\n0,1\n0.1,\x001\n")
    latin = _csv_error(b"t_s,mcp_deg\n0,1\n0.1,1\n# caf\xe9\n")
    assert "bytes, more than" in big and "binary" in binary and "UTF-8" in latin
    return Row("I5", "CSV huge / binary / non-UTF-8 / BOM", "size-limit E, binary E, decode E; a BOM is accepted",
               "-", None, None, "-", big.split(": ", 1)[1][:100])


def row_i6() -> Row:
    """Through the CLI: calibrate --user NAME --yes with each bad name, and with a name whose profile is a planted
    symlink to a file outside the calibration folder; no file anywhere is written or changed."""
    from click.testing import CliRunner
    from tracker_lite.cli import main
    with _tmp() as d:
        root = d / "calibration"
        root.mkdir()
        outside = d / "elsewhere.json"
        outside.write_text("{}")
        (root / "mallory.json").symlink_to(outside)                                 # a planted symlink
        env = {"TRACKER_LITE_CALIBRATION_DIR": str(root), "TRACKER_LITE_RUNS": str(d / "runs")}

        def state():
            return {str(p): (p.is_symlink(), p.read_bytes() if p.is_file() else b"")
                    for p in sorted(d.rglob("*"))}
        before = state()
        msgs = []
        for name in ("../x", "/etc/passwd", "a/b", "", ".", "a\x00b", "x" * 300, "mallory"):
            res = CliRunner().invoke(main, ["calibrate", "--user", name, "--yes"], env=env)
            text = (res.output or "") + (getattr(res, "stderr", "") or "")
            assert res.exit_code == 2, (name, res.exit_code, text)
            assert any(w in text for w in ("may only hold", "is empty", "is longer than", "does not stay inside")), \
                (name, text)
            msgs.append(next(ln for ln in text.splitlines() if ln.startswith("Error")))
        assert state() == before, "a file was written or changed"
        assert "does not stay inside" in msgs[-1] and outside.read_text() == "{}", msgs[-1]
    return Row("I6", "user names '../x', '/etc/passwd', 'a/b', '', '.', NUL, 300 chars, a symlinked file",
               "E 'invalid user name' / 'does not stay inside'; nothing outside touched", "-", None, None, "-",
               msgs[0][:100])


def row_i7() -> Row:
    from tracker_lite.hw.emulator import Emulator, ToyPlant
    from tracker_lite.hw.rig_env import open_rig_env
    msgs = []
    for over, key in (({"env.p_limit": 3}, "env.p_limit"), ({"env.p_limit_kpa": "lots"}, "env.p_limit_kpa"),
                      ({"env.p_limit_kpa": "nan"}, "env.p_limit_kpa"), ({"env.control_period_s": -0.1},
                                                                        "env.control_period_s"),
                      ({"env.rate_limit_kpa_s": 0}, "env.rate_limit_kpa_s")):
        try:
            make_config("default", over)
        except ConfigError as e:
            msgs.append(str(e))
            assert key in str(e), str(e)
        else:
            raise AssertionError(f"config {over} accepted")
    emu = Emulator(ToyPlant(), speed=5.0, seed=0, p_ceiling_kpa=250.0).start()
    try:
        try:
            open_rig_env(emu.path, make_config("default", {"env.p_limit_kpa": 300}), log=lambda m: None)
        except ValueError as e:
            msgs.append(str(e))
        else:
            raise AssertionError("p_limit above the firmware ceiling accepted")
        assert "above the rig's ceiling" in msgs[-1] and not any(isinstance(m, P.Arm) for _, _, m in emu.received)
    finally:
        emu.close()
    return Row("I7", "config: unknown key, wrong type, NaN, negative period, p_max above the ceiling",
               "E naming the key and its range; refuses to start", "- (never armed)", None, None, "-", msgs[2][:100])


def row_i8() -> Row:
    from tracker_lite.hw.emulator import Emulator, ToyPlant
    from tracker_lite.hw.rig_env import open_rig_env
    from tracker_lite.hw.serial_link import PortBusyError
    emu = Emulator(ToyPlant(), speed=2.0, seed=0).start()
    try:
        first = open_rig_env(emu.path, make_config(), log=lambda m: None)
        try:
            first.reset()
            try:
                open_rig_env(emu.path, make_config(), log=lambda m: None)
            except PortBusyError as e:
                msg = str(e)
            else:
                raise AssertionError("a second host opened the rig")
            assert "port busy" in msg and not first.step(np.array([50.0, 0.0]))[3]   # the first goes on
        finally:
            first.close()
    finally:
        emu.close()
    return Row("I8", "two hosts on one rig", "the second exits with E 'port busy'; the first is unaffected",
               "-", None, None, "-", msg[:100])


ROWS = {"D1": row_d1, "D2": row_d2, "D3": row_d3, "D4": row_d4, "D5": row_d5, "D6": row_d6,
        "M1": row_m1, "M2": row_m2, "M3": row_m3, "M4": row_m4, "M5": row_m5,
        "I1": row_i1, "I2": row_i2, "I3": row_i3, "I4": row_i4, "I5": row_i5, "I6": row_i6, "I7": row_i7,
        "I8": row_i8}
