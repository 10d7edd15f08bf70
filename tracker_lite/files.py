"""Crash-safe file I/O: every file that matters is written temp-then-rename with fsync.

Readers never unpickle: `.npz` files are opened with `allow_pickle=False`, and a damaged
file raises `DamagedFileError` naming the file and, where known, the key.

Before the rename, the temp file is read back and compared with what was meant (and, for
`.npz`, by an optional `verify` that reloads it), so a file that did not reach the disk intact
is never promoted over the previous copy. A full, read-only or forbidden disk (ENOSPC, EDQUOT,
EFBIG, EROFS, EACCES, EPERM) raises `StorageError` saying so; the temp file is removed and the previous copy is kept.
`write_manifest` / `check_manifest` keep a sidecar `<file>.sha256` (sha256, size) for
files whose corruption a loader must notice (checkpoints).
"""
from __future__ import annotations

import errno
import hashlib
import io
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np


class DamagedFileError(ValueError):
    """A file on disk is truncated, corrupt, pickled or of the wrong shape."""


class StorageError(OSError):
    """The disk refused a write (full, over quota, file too large, read-only); nothing was replaced."""


STORAGE_ERRNOS = {errno.ENOSPC: "the disk is full", errno.EDQUOT: "the disk quota is exceeded",
                  errno.EFBIG: "the file is larger than the system allows", errno.EROFS: "the file system is read-only",
                  errno.EACCES: "writing there is not permitted (permission denied)",
                  errno.EPERM: "the operation is not permitted"}
MANIFEST_SUFFIX = ".sha256"          # JSON inside; not *.json, so no loader of .json files meets it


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


def atomic_write_bytes(path: str | os.PathLike, data: bytes,
                       verify: Callable[[Path], None] | None = None) -> Path:
    """Write `data` to `path` atomically: temp file in the same folder, fsync, read back and compare
    (then `verify(temp)` if given, which raises to refuse it), rename. StorageError on a full disk."""
    path = Path(path)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        if Path(tmp).read_bytes() != data:
            raise DamagedFileError(f"{path}: the bytes read back differ from those written; not saved, "
                                   f"the previous copy is kept (check the storage)")
        if verify is not None:
            verify(Path(tmp))
        os.replace(tmp, path)
    except BaseException as e:
        if tmp is not None:
            try:
                os.unlink(tmp)
            except OSError:
                pass
        if isinstance(e, OSError) and e.errno in STORAGE_ERRNOS:
            raise StorageError(e.errno, f"storage: {STORAGE_ERRNOS[e.errno]} while writing {path} "
                                        f"({os.strerror(e.errno)}); nothing was replaced, the previous copy "
                                        f"is kept. Free space, fix the folder's permissions or remount it "
                                        f"read-write, then resume") from e
        raise
    _fsync_dir(path.parent)
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> Path:
    return atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n")


def atomic_save_npz(path: str | os.PathLike, arrays: Mapping[str, np.ndarray],
                    verify: Callable[[Path], None] | None = None) -> Path:
    """Save a flat dict of arrays as an uncompressed `.npz`, atomically. Object arrays are refused."""
    for k, v in arrays.items():
        if np.asarray(v).dtype == object:
            raise TypeError(f"refusing to save object array under key {k!r}")
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return atomic_write_bytes(path, buf.getvalue(), verify)


def manifest_path(path: str | os.PathLike) -> Path:
    path = Path(path)
    return path.with_name(path.name + MANIFEST_SUFFIX)


def sha256_of(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_manifest(path: str | os.PathLike, **info: Any) -> Path:
    """Write `<path>.sha256` (sha256, size, `info`) atomically, after the file itself."""
    path = Path(path)
    return atomic_write_json(manifest_path(path), {"file": path.name, "sha256": sha256_of(path),
                                                   "bytes": path.stat().st_size, **info})


def check_manifest(path: str | os.PathLike, required: bool = True) -> None:
    """DamagedFileError unless `<path>.sha256` exists (if `required`) and matches the file."""
    path = Path(path)
    mpath = manifest_path(path)
    if not mpath.is_file():
        if required:
            raise DamagedFileError(f"{path}: no manifest {mpath.name}; treated as damaged (written by a crashed "
                                   f"or foreign writer?)")
        return
    try:
        man = json.loads(mpath.read_text(encoding="utf-8"))
        want = str(man["sha256"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise DamagedFileError(f"{path}: unreadable manifest {mpath.name} ({e}); treated as damaged") from e
    got = sha256_of(path)
    if got != want:
        raise DamagedFileError(f"{path}: sha256 {got[:12]}... does not match its manifest ({want[:12]}...); "
                               f"the file changed after it was written: treated as damaged, not loaded")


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
                except ValueError as e:         # numpy's own text advises unpickling: never passed on
                    what = "a pickled object" if "pickle" in str(e) else "a damaged array"
                    raise DamagedFileError(f"{path}: key {k!r} holds {what}; refusing to load it") from e
    except DamagedFileError:
        raise
    except FileNotFoundError:
        raise
    except ValueError as e:             # neither zip nor .npy: numpy guesses a pickle and says load it unsafely
        raise DamagedFileError(f"{path}: not a readable .npz file (neither a zip archive of arrays nor one array: "
                               "damaged or not written by tracker-lite); it is not loaded") from e
    except (zipfile.BadZipFile, EOFError, OSError, KeyError) as e:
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
