"""Replay: round-trip, window sampling, damaged files, concurrency, capacity."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from tracker_lite.run.replay import BASE_LIST, KEYS, ChunkWriter, Replay, mark_base_chunks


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


def _seeded_from_base(tmp_path, n_old=30, n_new=3):
    """A run dir whose replay has n_old chunks listed as base chunks (episodes 0..) and n_new of its own (100..)."""
    base = Replay(tmp_path / "base", seed=0)
    old = [base.add(chunk(20, episode=e)) for e in range(n_old)]
    new_dir = tmp_path / "new"
    new_dir.mkdir()
    for p in old:
        (new_dir / p.name).write_bytes(p.read_bytes())
    mark_base_chunks(new_dir, [p.name for p in old])
    own = Replay(new_dir, seed=0)
    for e in range(n_new):
        own.add(chunk(20, episode=100 + e))
    return new_dir


def _this_fitting_share(r, rows=4000):
    b = r.sample(rows, 10)
    return float(np.mean(b["obs"][:, 0, 0] >= 100_000))


@pytest.mark.parametrize("fraction", [0.25, 0.5, 0.9])
def test_this_fitting_share_holds_across_a_reload(tmp_path, fraction):
    new_dir = _seeded_from_base(tmp_path)
    r = Replay(new_dir, seed=3, this_fitting_share=fraction)     # a resume: the new chunks come from disk too
    assert r.this_fitting_steps == 3 * 20 and r.steps == 33 * 20
    share = _this_fitting_share(r)
    assert abs(share - fraction) < 4 * np.sqrt(fraction * (1 - fraction) / 4000)   # ~4 sigma
    b = r.sample(64, 10)                                       # windows still well formed
    assert (np.diff(b["obs"][..., 0], axis=1) == 1).all() and b["is_first"][:, 0].all()


def test_this_fitting_share_zero_is_the_uniform_draw(tmp_path):
    new_dir = _seeded_from_base(tmp_path)
    marked = Replay(new_dir, seed=5)
    assert marked.this_fitting_steps == 3 * 20
    share = _this_fitting_share(marked)
    assert abs(share - 3 / 33) < 0.03                          # uniform over chunks: 3 of 33 are new
    marked = Replay(new_dir, seed=7, this_fitting_share=0.0)
    (new_dir / BASE_LIST).unlink()
    plain = Replay(new_dir, seed=7)
    assert plain.this_fitting_steps == plain.steps
    a, b = marked.sample(32, 10), plain.sample(32, 10)
    for k in KEYS:                                             # same seed, same draws as without any marking
        np.testing.assert_array_equal(a[k], b[k])


def test_this_fitting_share_falls_back_to_uniform_without_both_groups(tmp_path):
    r = Replay(tmp_path, seed=0, this_fitting_share=0.5)         # nothing marked: every chunk is this fitting's
    for e in range(4):
        r.add(chunk(20, episode=e))
    assert r.sample(8, 10)["obs"].shape == (8, 10, 4)
    with pytest.raises(ValueError, match="this_fitting_share"):
        Replay(tmp_path, this_fitting_share=1.5)


def test_sample_says_which_rows_are_this_fittings(tmp_path):
    new_dir = _seeded_from_base(tmp_path)
    r = Replay(new_dir, seed=2, this_fitting_share=0.5)
    b = r.sample(256, 10)
    assert b["this_fitting"].shape == (256,) and b["this_fitting"].dtype == bool
    np.testing.assert_array_equal(b["this_fitting"], b["obs"][:, 0, 0] >= 100_000)   # episodes 100.. are this run's
    assert 0 < b["this_fitting"].sum() < 256
    plain = Replay(tmp_path / "plain", seed=0)                 # a first training: every row is its own
    plain.add(chunk(20, episode=0))
    assert plain.sample(4, 10)["this_fitting"].all()
