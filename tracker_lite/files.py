"""Crash-safe file I/O: every file that matters is written temp-then-rename with fsync.

Readers never unpickle: `.npz` files are opened with `allow_pickle=False`, and a damaged
file raises `DamagedFileError` naming the file and, where known, the key.
"""
from __future__ import annotations

import io
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np


class DamagedFileError(ValueError):
    """A file on disk is truncated, corrupt, pickled or of the wrong shape."""


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write `data` to `path` atomically: temp file in the same folder, fsync, rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    _fsync_dir(path.parent)
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n")


def atomic_save_npz(path: str | os.PathLike, arrays: Mapping[str, np.ndarray]) -> Path:
    """Save a flat dict of arrays as an uncompressed `.npz`, atomically. Object arrays are refused."""
    for k, v in arrays.items():
        if np.asarray(v).dtype == object:
            raise TypeError(f"refusing to save object array under key {k!r}")
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return atomic_write_bytes(path, buf.getvalue())


def load_npz(path: str | os.PathLike, expected: Mapping[str, tuple] | None = None) -> dict[str, np.ndarray]:
    """Load every array of an `.npz` without pickle; check shapes against `expected` if given.

    Raises DamagedFileError naming the file (and key) when the file is truncated, holds a
    pickled object, lacks a key or has a wrong shape.
    """
    path = Path(path)
    out: dict[str, np.ndarray] = {}
    try:
        with np.load(path, allow_pickle=False) as f:
            for k in f.files:
                try:
                    out[k] = f[k]
                except ValueError as e:
                    raise DamagedFileError(f"{path}: key {k!r} holds a pickled object ({e}); refusing to load") from e
    except DamagedFileError:
        raise
    except FileNotFoundError:
        raise
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as e:
        raise DamagedFileError(f"{path}: not a readable .npz file ({type(e).__name__}: {e})") from e
    if expected is not None:
        for k, shape in expected.items():
            if k not in out:
                raise DamagedFileError(f"{path}: missing key {k!r}")
            if tuple(out[k].shape) != tuple(shape):
                raise DamagedFileError(
                    f"{path}: key {k!r} has shape {tuple(out[k].shape)}, expected {tuple(shape)}")
    return out


def append_jsonl(path: str | os.PathLike, record: Mapping[str, Any]) -> None:
    """Append one JSON record and flush, so a crash loses at most the line being written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(dict(record), sort_keys=True) + "\n")
        f.flush()
