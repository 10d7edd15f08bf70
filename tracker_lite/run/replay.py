"""On-disk replay of experience: one `.npz` per episode chunk, uniform (B, T) window sampling.

Each file holds one chunk (at most `chunk_len` steps) of one episode, so a crash loses at most
the chunk being collected. Per step t (DreamerV2's convention, DESIGN.md section 2):

    obs[t]       observation o_t, raw units [angle_deg (n), velocity_dps (n), pressure_kpa (m)]
    action[t]    a_{t-1} in [-1, 1]^m, the action that led to o_t (zeros at an episode's start)
    reward[t]    r_t = reward(o_t, target_t): the reward of arriving at o_t
    target[t]    target angle (deg) and velocity (deg/s) of step t, (2n,)
    tau[t]       tau_t: targets of steps t+1 .. t+l (raw units), what the actor sees at t
    tau_prev[t]  tau_{t-1}: targets of steps t .. t+l-1, what the reward predictor sees at t
    is_first[t], is_last[t]

Thread-safe: the collector adds while the learner samples.
"""
from __future__ import annotations

import os
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..files import DamagedFileError, atomic_save_npz, load_npz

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


@dataclass
class Replay:
    """Episode chunks on disk under `directory`, mirrored in memory up to `capacity` steps."""

    directory: Path
    capacity: int = 1_000_000
    seed: int = 0
    chunks: list[dict[str, np.ndarray]] = field(default_factory=list, init=False)
    skipped: list[str] = field(default_factory=list, init=False)
    total_added: int = field(default=0, init=False)

    def __post_init__(self) -> None:
        self.directory = Path(self.directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._rng = np.random.default_rng(self.seed)
        self._steps = 0
        self._load_existing()

    # -- persistence ---------------------------------------------------------------
    def _load_existing(self) -> None:
        for path in sorted(self.directory.glob("*.npz")):
            try:
                data = load_npz(path)
                validate_chunk(data, str(path))
            except (DamagedFileError, ValueError) as e:
                self.skipped.append(f"{path.name}: {e}")
                continue
            self._append(data)

    def add(self, data: dict[str, np.ndarray]) -> Path:
        """Write one chunk atomically, then make it sampleable. Returns the file written."""
        data = {k: np.asarray(data[k]) for k in KEYS}
        length = validate_chunk(data)
        name = f"{time.strftime('%Y%m%dT%H%M%S')}-{time.time_ns() % 10**9:09d}-{uuid.uuid4().hex[:6]}-{length}.npz"
        path = atomic_save_npz(self.directory / name, data)
        with self._lock:
            self._append(data)
            self.total_added += length
        return path

    def _append(self, data: dict[str, np.ndarray]) -> None:
        self.chunks.append(data)
        self._steps += len(data["obs"])
        while self._steps > self.capacity and len(self.chunks) > 1:
            old = self.chunks.pop(0)
            self._steps -= len(old["obs"])

    # -- sampling ------------------------------------------------------------------
    @property
    def steps(self) -> int:
        return self._steps

    def num_windows(self, seq_len: int) -> int:
        with self._lock:
            return sum(max(0, len(c["obs"]) - seq_len + 1) for c in self.chunks)

    def sample(self, batch: int, seq_len: int, rng: np.random.Generator | None = None) -> dict[str, np.ndarray]:
        """Uniform (B, T) windows, each inside one chunk, with is_first forced at the window start."""
        rng = rng or self._rng
        with self._lock:
            eligible = [c for c in self.chunks if len(c["obs"]) >= seq_len]
            if not eligible:
                raise ValueError(f"replay holds no chunk of at least {seq_len} steps yet ({self._steps} steps)")
            picks = rng.integers(0, len(eligible), size=batch)
            out = {k: [] for k in KEYS}
            for i in picks:
                c = eligible[i]
                start = int(rng.integers(0, len(c["obs"]) - seq_len + 1))
                for k in KEYS:
                    out[k].append(c[k][start:start + seq_len])
        batch_data = {k: np.stack(v) for k, v in out.items()}       # (B, T, ...)
        batch_data["is_first"] = batch_data["is_first"].copy()
        batch_data["is_first"][:, 0] = True
        return batch_data

    def episodes_on_disk(self) -> list[Path]:
        return sorted(self.directory.glob("*.npz"))


class ChunkWriter:
    """Accumulates steps of one episode and flushes chunks of at most `chunk_len` to the replay."""

    def __init__(self, replay: Replay, chunk_len: int) -> None:
        self.replay, self.chunk_len = replay, chunk_len
        self._buf: dict[str, list] = {k: [] for k in KEYS}

    def __len__(self) -> int:
        return len(self._buf["obs"])

    def add(self, step: dict[str, np.ndarray]) -> Path | None:
        """Add one step (dict of KEYS); flush when the episode ends or the chunk is full."""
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
