"""On-disk replay of experience: one `.npz` per episode chunk, uniform (B, T) window sampling.

Each file holds one chunk (at most `chunk_len` steps) of one episode, so a crash loses at most
the chunk being collected. Per step t (DreamerV2's convention):

    obs[t]       observation o_t, raw units [angle_deg (n), velocity_dps (n), pressure_kpa (m)]
    action[t]    a_{t-1} in [-1, 1]^m, the action that led to o_t (zeros at an episode's start)
    reward[t]    r_t = reward(o_t, target_t): the reward of arriving at o_t
    target[t]    target angle (deg) and velocity (deg/s) of step t, (2n,)
    tau[t]       tau_t: targets of steps t+1 .. t+l (raw units), what the actor sees at t
    tau_prev[t]  tau_{t-1}: targets of steps t .. t+l-1, what the reward predictor sees at t
    is_first[t], is_last[t]

Thread-safe: the collector adds while the learner samples.

This fitting vs earlier ones (fine-tuning, model/fitting.py): a run seeded with another run's
episodes lists their file names in `episodes/base-chunks.json` (written by `mark_base_chunks`);
every other chunk, whether added by this process or loaded at start-up after a resume, is of
this fitting (collected in this run). With `this_fitting_share` f > 0 each batch row comes from
this fitting's chunks with probability f and from the listed earlier ones otherwise (uniform over
chunks within each group; uniform over all when either group has no eligible chunk). f = 0 (the
default) is the plain uniform draw. Every batch says which rows are this fitting's: `this_fitting`.
"""
from __future__ import annotations

import json
import os
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..files import DamagedFileError, atomic_save_npz, atomic_write_json, load_npz
from .guard import finite_row

BASE_LIST = "base-chunks.json"     # in the episodes dir: file names of chunks linked from an earlier run
KEYS = ("obs", "action", "reward", "target", "tau", "tau_prev", "is_first", "is_last")


def validate_chunk(data: dict[str, np.ndarray], where: str = "chunk") -> int:
    """Check a chunk's keys and lengths; return its length. Raises ValueError naming the key."""
    missing = [k for k in KEYS if k not in data]
    if missing:
        raise ValueError(f"{where}: missing keys {missing}")
    length = len(data["obs"])
    for k in KEYS:
        if len(data[k]) != length:
            raise ValueError(f"{where}: key {k!r} has {len(data[k])} steps, obs has {length}")
        if data[k].dtype.kind == "f" and not np.all(np.isfinite(data[k])):
            raise ValueError(f"{where}: key {k!r} holds non-finite values")
    if length < 1:
        raise ValueError(f"{where}: empty chunk")
    return length


def mark_base_chunks(directory: Path, names: list[str]) -> Path:
    """Record (atomically) that these chunk files in `directory` come from an earlier run."""
    return atomic_write_json(Path(directory) / BASE_LIST, {"chunks": sorted(str(n) for n in names)})


def load_base_chunks(directory: Path) -> set[str]:
    """File names listed by `mark_base_chunks` (empty when the run was not seeded from another)."""
    path = Path(directory) / BASE_LIST
    if not path.is_file():
        return set()
    try:
        names = json.loads(path.read_text(encoding="utf-8"))["chunks"]
    except (ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: damaged list of base chunks ({e}); delete it to treat every chunk as this fitting's") from None
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise ValueError(f"{path}: 'chunks' must be a list of file names; delete it to treat every chunk as this fitting's")
    return set(names)


@dataclass
class Replay:
    """Episode chunks on disk under `directory`, mirrored in memory up to `capacity` steps."""

    directory: Path
    capacity: int = 1_000_000
    seed: int = 0
    this_fitting_share: float = 0.0    # share of each batch drawn from this fitting's chunks (module doc); 0 = uniform
    chunks: list[dict[str, np.ndarray]] = field(default_factory=list, init=False)
    skipped: list[str] = field(default_factory=list, init=False)
    total_added: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        self.directory = Path(self.directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        if not 0.0 <= float(self.this_fitting_share) <= 1.0:
            raise ValueError(f"this_fitting_share={self.this_fitting_share}: must be in [0, 1] "
                             "(finetune.this_fitting_share)")
        self._this_fitting: list[bool] = []    # parallel to self.chunks: collected in this run (this fitting)?
        self._base_names = load_base_chunks(self.directory)
        self._lock = threading.Lock()
        self._rng = np.random.default_rng(self.seed)
        self._steps = 0
        self._load_existing()

    # -- persistence ---------------------------------------------------------------
    def _load_existing(self) -> None:
        self._load_files(sorted(self.directory.glob("*.npz")))

    def _load_files(self, paths) -> int:
        """Add these chunk files (damaged ones skipped and named in `skipped`); return how many steps came in."""
        added = 0
        for path in paths:
            try:
                data = load_npz(path)
                validate_chunk(data, str(path))
            except (DamagedFileError, ValueError) as e:
                self.skipped.append(f"{path.name}: {e}")
                continue
            with self._lock:
                self._append(data, this_fitting=path.name not in self._base_names)
            added += len(data["obs"])
        return added

    def add(self, data: dict[str, np.ndarray]) -> Path:
        """Write one chunk atomically, then make it sampleable. Returns the file written."""
        data = {k: np.asarray(data[k]) for k in KEYS}
        length = validate_chunk(data)
        name = f"{time.strftime('%Y%m%dT%H%M%S')}-{time.time_ns() % 10**9:09d}-{uuid.uuid4().hex[:6]}-{length}.npz"
        path = atomic_save_npz(self.directory / name, data)
        with self._lock:
            self._append(data, this_fitting=True)
            self.total_added += length
        return path

    def _append(self, data: dict[str, np.ndarray], this_fitting: bool) -> None:
        self.chunks.append(data)
        self._this_fitting.append(bool(this_fitting))
        self._steps += len(data["obs"])
        while self._steps > self.capacity and len(self.chunks) > 1:
            old = self.chunks.pop(0)
            self._this_fitting.pop(0)
            self._steps -= len(old["obs"])

    # -- sampling ------------------------------------------------------------------
    @property
    def steps(self) -> int:
        return self._steps

    @property
    def this_fitting_steps(self) -> int:
        """Steps held in memory from this fitting's chunks (collected in this run, not listed as base chunks)."""
        with self._lock:
            return sum(len(c["obs"]) for c, r in zip(self.chunks, self._this_fitting) if r)

    def num_windows(self, seq_len: int) -> int:
        with self._lock:
            return sum(max(0, len(c["obs"]) - seq_len + 1) for c in self.chunks)

    def sample(self, batch: int, seq_len: int, rng: np.random.Generator | None = None) -> dict[str, np.ndarray]:
        """(B, T) windows, each inside one chunk, with is_first forced at the window start.

        Chunks are picked uniformly, or with `this_fitting_share` of the rows from this fitting's chunks (module
        doc). `this_fitting` (B,) says which rows are this fitting's (imagination may start only from those).
        """
        rng = rng or self._rng
        with self._lock:
            pairs = [(c, r) for c, r in zip(self.chunks, self._this_fitting) if len(c["obs"]) >= seq_len]
            if not pairs:
                raise ValueError(f"replay holds no chunk of at least {seq_len} steps yet ({self._steps} steps)")
            picked = self._pick(pairs, batch, rng)
            out = {k: [] for k in KEYS}
            for c, _ in picked:
                start = int(rng.integers(0, len(c["obs"]) - seq_len + 1))
                for k in KEYS:
                    out[k].append(c[k][start:start + seq_len])
        batch_data = {k: np.stack(v) for k, v in out.items()}       # (B, T, ...)
        batch_data["is_first"] = batch_data["is_first"].copy()
        batch_data["is_first"][:, 0] = True
        batch_data["this_fitting"] = np.array([r for _, r in picked], bool)   # (B,) row of this fitting?
        return batch_data

    def _pick(self, pairs: list, batch: int, rng: np.random.Generator) -> list:
        """`batch` (chunk, this fitting?) pairs: uniform, or each row this fitting's with probability
        this_fitting_share (lock held)."""
        f = float(self.this_fitting_share)
        new = [pr for pr in pairs if pr[1]]
        old = [pr for pr in pairs if not pr[1]]
        if f <= 0.0 or not new or not old:
            return [pairs[i] for i in rng.integers(0, len(pairs), size=batch)]   # uniform over all chunks (DreamerV2)
        from_new = rng.random(batch) < f                                              # (B,)
        i_new = rng.integers(0, len(new), size=batch)
        i_old = rng.integers(0, len(old), size=batch)
        return [new[a] if take else old[b] for take, a, b in zip(from_new, i_new, i_old)]

    def episodes_on_disk(self) -> list[Path]:
        return sorted(self.directory.glob("*.npz"))


class ChunkWriter:
    """Accumulates steps of one episode and flushes chunks of at most `chunk_len` to the replay."""

    def __init__(self, replay: Replay, chunk_len: int) -> None:
        self.replay, self.chunk_len = replay, chunk_len
        self._buf: dict[str, list] = {k: [] for k in KEYS}
        self.dropped_rows = 0                  # rows with a non-finite value, dropped (run/guard.py)
        self._restart = False

    def __len__(self) -> int:
        return len(self._buf["obs"])

    def add(self, step: dict[str, np.ndarray]) -> Path | None:
        """Add one step (dict of KEYS); flush when the episode ends or the chunk is full. A row with a
        non-finite value is dropped and counted; the rows before it are flushed as one chunk and the
        next row starts a new sequence (is_first), so no training window spans the gap."""
        if not finite_row(step):
            self.dropped_rows += 1
            self._restart = True
            return self.flush()
        if self._restart:
            step, self._restart = {**step, "is_first": np.asarray(True)}, False
        for k in KEYS:
            self._buf[k].append(np.asarray(step[k]))
        if bool(step["is_last"]) or len(self) >= self.chunk_len:
            return self.flush()
        return None

    def flush(self) -> Path | None:
        """Write whatever is buffered (also called on a fault, so collected data is kept)."""
        if not len(self):
            return None
        data = {k: np.stack(v) for k, v in self._buf.items()}
        self._buf = {k: [] for k in KEYS}
        return self.replay.add(data)
