"""Save and load parameter trees (with optional Adam state and extra arrays) as one `.npz`.

Layout of the file (flat keys): "params/<tree key>", "opt/m/<tree key>", "opt/v/<tree key>",
"opt/t" (0-d int64), "extra/<name>", "meta/format". Writes are atomic (temp file, fsync,
rename, via `tracker_lite.files`); reads never unpickle. A file that is truncated, holds a
pickled object, lacks or adds a key, or has a wrong shape, dtype or a non-finite value is
refused with `DamagedFileError` naming the file and the key.

Every save is verified before it replaces anything: the temp file is reloaded and each array
compared bit for bit with what was meant (a checkpoint that does not read back is never
promoted), then a manifest `<file>.sha256` (sha256) is written beside it. A load checks
the manifest when there is one (a changed file is refused) and, with `require_manifest`, refuses
a file without one.
"""
from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np

from ..files import DamagedFileError, atomic_save_npz, check_manifest, load_npz, write_manifest
from .tree import flatten, unflatten

FORMAT = 1


def save_params(path: str | os.PathLike, params: dict, opt_state: dict | None = None,
                extra: dict[str, np.ndarray] | None = None) -> Path:
    """Write params [+ Adam state] [+ extra arrays] atomically to one `.npz`; returns the path."""
    arrays: dict[str, np.ndarray] = {"meta/format": np.array(FORMAT, np.int64)}
    for k, v in flatten(params).items():
        arrays[f"params/{k}"] = np.asarray(v)
    if opt_state is not None:
        for part in ("m", "v"):
            for k, v in flatten(opt_state[part]).items():
                arrays[f"opt/{part}/{k}"] = np.asarray(v)
        arrays["opt/t"] = np.array(int(opt_state["t"]), np.int64)
    for k, v in (extra or {}).items():
        arrays[f"extra/{k}"] = np.asarray(v)

    def verify(tmp: Path) -> None:
        back = load_npz(tmp)
        for k, v in arrays.items():
            if k not in back or back[k].dtype != v.dtype or back[k].shape != v.shape \
                    or back[k].tobytes() != np.ascontiguousarray(v).tobytes():
                raise DamagedFileError(f"{path}: key {k!r} did not read back as written; not saved, the previous "
                                       f"checkpoint is kept (check the storage)")

    out = atomic_save_npz(path, arrays, verify)
    write_manifest(out, format=FORMAT, keys=len(arrays))
    return out


def _split_keys(path: Path, data: dict) -> tuple[dict, dict, dict]:
    params, opt, extra = {}, {}, {}
    for k, v in data.items():
        head, _, rest = k.partition("/")
        if head == "params" and rest:
            params[rest] = v
        elif head == "opt" and rest:
            opt[rest] = v
        elif head == "extra" and rest:
            extra[rest] = v
        elif k != "meta/format":
            raise DamagedFileError(f"{path}: unexpected key {k!r}; not a tracker-lite parameter file")
    if not params:
        raise DamagedFileError(f"{path}: no 'params/...' keys; not a tracker-lite parameter file")
    fmt = data.get("meta/format")
    if fmt is None or np.shape(fmt) != () or np.asarray(fmt).dtype.kind not in "iu" or int(fmt) != FORMAT:
        raise DamagedFileError(f"{path}: key 'meta/format' missing or not {FORMAT}; not a tracker-lite parameter file")
    return params, opt, extra


def _check_against(path: Path, got: dict, want: dict, what: str) -> None:
    for k, ref in want.items():
        if k not in got:
            raise DamagedFileError(f"{path}: missing key {(what + k)!r}")
        a, ref = got[k], np.asarray(ref)
        if a.shape != ref.shape:
            raise DamagedFileError(f"{path}: key {(what + k)!r} has shape {a.shape}, expected {ref.shape}")
        if a.dtype != ref.dtype:
            raise DamagedFileError(f"{path}: key {(what + k)!r} has dtype {a.dtype}, expected {ref.dtype}")
    for k in got.keys() - want.keys():
        raise DamagedFileError(f"{path}: unexpected key {(what + k)!r}")


def _check_finite(path: Path, flat: dict, what: str) -> None:
    for k, a in flat.items():
        if a.dtype.kind not in "fiu":
            raise DamagedFileError(f"{path}: key {(what + k)!r} has non-numeric dtype {a.dtype}")
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise DamagedFileError(f"{path}: key {(what + k)!r} holds NaN or Inf")


def _truncation_site(path: Path) -> str | None:
    """Walk the zip's local headers and say where the data stops: inside which key, or after which."""
    try:
        data = path.read_bytes()
    except OSError:
        return None
    pos, last = 0, None
    while pos + 30 <= len(data) and data[pos:pos + 4] == b"PK\x03\x04":
        flags, csize, nlen, xlen = struct.unpack("<2xH10xI4xHH", data[pos + 4:pos + 30])
        name = data[pos + 30:pos + 30 + nlen].decode("utf-8", "replace")
        name = name[:-4] if name.endswith(".npy") else name
        extra = data[pos + 30 + nlen:pos + 30 + nlen + xlen]
        if csize == 0xFFFFFFFF and extra[:2] == b"\x01\x00" and len(extra) >= 20:
            csize = struct.unpack("<Q", extra[12:20])[0]            # zip64: uncompressed, then compressed size
        if flags & 0x08:                          # sizes in a trailing descriptor: cannot tell
            return None
        end = pos + 30 + nlen + xlen + csize
        if end > len(data):
            return f"truncated inside key {name!r}"
        pos, last = end, name
    if last is None:
        return None
    if data[pos:pos + 4] == b"PK\x01\x02":
        return f"truncated in the zip directory (arrays up to key {last!r} are complete)"
    return f"truncated after key {last!r}"


def load_params(path: str | os.PathLike, like: dict | None = None,
                require_manifest: bool = False) -> tuple[dict, dict | None, dict]:
    """Load (params, opt_state or None, extra); with `like`, every key, shape and dtype must match."""
    path = Path(path)
    try:
        data = load_npz(path)                     # refuses truncated and pickled files
    except DamagedFileError as e:
        site = _truncation_site(path)
        if site is None:
            raise
        raise DamagedFileError(f"{path}: {site}; {e}") from e
    check_manifest(path, required=require_manifest)     # what the zip's own CRCs cannot see
    fp, fo, extra = _split_keys(path, data)
    if like is not None:
        _check_against(path, fp, flatten(like), "params/")
    _check_finite(path, fp, "params/")
    opt_state = None
    if fo:
        t = fo.pop("t", None)
        if t is None or t.shape != () or t.dtype.kind not in "iu" or int(t) < 0:
            raise DamagedFileError(f"{path}: key 'opt/t' missing or not a non-negative integer scalar")
        parts = {}
        for part in ("m", "v"):
            flat = {k[len(part) + 1:]: v for k, v in fo.items() if k.startswith(part + "/")}
            _check_against(path, flat, fp, f"opt/{part}/")
            _check_finite(path, flat, f"opt/{part}/")
            parts[part] = unflatten(flat)
        stray = [k for k in fo if not (k.startswith("m/") or k.startswith("v/"))]
        if stray:
            raise DamagedFileError(f"{path}: unexpected key 'opt/{stray[0]}'")
        opt_state = {"m": parts["m"], "v": parts["v"], "t": int(t)}
    return unflatten(fp), opt_state, extra
