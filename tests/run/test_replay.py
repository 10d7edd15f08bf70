"""Replay: round-trip, window sampling, damaged files, concurrency, capacity."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from tracker_lite.run.replay import KEYS, ChunkWriter, Replay


def chunk(T, start=0, first=True, last=True, episode=0.0):
    return {"obs": np.stack([np.arange(start, start + T)] * 4, 1).astype(np.float32) + 1000 * episode,
            "action": np.zeros((T, 2), np.float32), "reward": np.zeros(T, np.float32),
            "target": np.zeros((T, 2), np.float32), "tau": np.zeros((T, 6), np.float32),
            "tau_prev": np.zeros((T, 6), np.float32),
            "is_first": np.eye(1, T, 0, dtype=bool)[0] & first, "is_last": np.eye(1, T, T - 1, dtype=bool)[0] & last}


def test_round_trip_and_reload(tmp_path):
    r = Replay(tmp_path, seed=0)
    c = chunk(20)
    r.add(c)
    r2 = Replay(tmp_path, seed=0)
    assert r2.steps == 20 and not r2.skipped
    for k in KEYS:
        np.testing.assert_array_equal(r2.chunks[0][k], c[k])


def test_windows_stay_inside_one_episode_and_start_first(tmp_path):
    r = Replay(tmp_path, seed=1)
    for e in range(5):
        r.add(chunk(30, episode=e))
    b = r.sample(64, 10)
    assert b["obs"].shape == (64, 10, 4)
    assert b["is_first"][:, 0].all()
    episode = b["obs"][..., 0] // 1000
    assert (episode == episode[:, :1]).all()                       # never crosses an episode
    assert (np.diff(b["obs"][..., 0], axis=1) == 1).all()           # consecutive steps


def test_short_chunks_are_kept_but_not_sampled(tmp_path):
    r = Replay(tmp_path, seed=0)
    r.add(chunk(5))
    with pytest.raises(ValueError, match="no chunk of at least 10"):
        r.sample(2, 10)
    assert r.steps == 5


def test_damaged_file_is_skipped_with_its_name(tmp_path):
    r = Replay(tmp_path, seed=0)
    good = r.add(chunk(20))
    bad = r.add(chunk(20, episode=1))
    bad.write_bytes(bad.read_bytes()[:100])                         # truncated
    (tmp_path / "zzz-garbage.npz").write_bytes(b"not a zip file")
    r2 = Replay(tmp_path, seed=0)
    assert r2.steps == 20
    assert len(r2.skipped) == 2
    assert any(bad.name in s for s in r2.skipped) and any("zzz-garbage.npz" in s for s in r2.skipped)
    assert good.exists()


def test_non_finite_or_inconsistent_chunks_are_refused(tmp_path):
    r = Replay(tmp_path)
    c = chunk(10)
    c["reward"][3] = np.nan
    with pytest.raises(ValueError, match="reward"):
        r.add(c)
    c = chunk(10)
    c["tau"] = c["tau"][:-1]
    with pytest.raises(ValueError, match="tau"):
        r.add(c)
    assert not list(tmp_path.glob("*.npz"))


def test_capacity_evicts_oldest_from_memory(tmp_path):
    r = Replay(tmp_path, capacity=50)
    for e in range(4):
        r.add(chunk(20, episode=e))
    assert r.steps <= 50
    assert r.chunks[0]["obs"][0, 0] >= 1000                        # episode 0 evicted


def test_chunk_writer_flushes_full_chunks_and_on_episode_end(tmp_path):
    r = Replay(tmp_path)
    w = ChunkWriter(r, chunk_len=8)
    c = chunk(20)
    for t in range(20):
        w.add({k: c[k][t] for k in KEYS})
    assert [len(x["obs"]) for x in r.chunks] == [8, 8, 4]
    assert len(list(tmp_path.glob("*.npz"))) == 3


def test_concurrent_add_and_sample(tmp_path):
    r = Replay(tmp_path, seed=0)
    r.add(chunk(20))
    errors = []

    def writer():
        try:
            for e in range(30):
                r.add(chunk(20, episode=e + 1))
        except Exception as exc:     # pragma: no cover - reported below
            errors.append(exc)

    def sampler():
        try:
            for _ in range(200):
                b = r.sample(8, 10)
                assert (np.diff(b["obs"][..., 0], axis=1) == 1).all()
        except Exception as exc:     # pragma: no cover
            errors.append(exc)

    ts = [threading.Thread(target=writer), threading.Thread(target=sampler)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(30)
    assert not errors
    assert r.steps == 31 * 20
