"""A refusing disk for tests: an `os` for tracker_lite.files whose fsync of a replay chunk fails (ENOSPC by default,
or any errno: EACCES, EPERM, EROFS, ...)."""
from __future__ import annotations

import errno
import os
from typing import Callable


class FullDisk:
    """The first `ok` chunk writes go through, then every one fails with `err` until `full` is cleared.

    `clock` (optional, device ms) stamps the first refusal in `refused_at_ms`, for rows that time the vent."""

    def __init__(self, ok: int, clock: Callable[[], int] | None = None, err: int = errno.ENOSPC):
        self.ok, self.full, self.refused, self.clock, self.err = ok, True, 0, clock, err
        self.refused_at_ms: int | None = None

    def __getattr__(self, name):
        return getattr(os, name)

    def fsync(self, fd):
        try:
            is_chunk = "/episodes/" in os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            is_chunk = False
        if is_chunk and self.ok > 0:
            self.ok -= 1
        elif is_chunk and self.full:
            self.refused += 1
            if self.refused_at_ms is None and self.clock is not None:
                self.refused_at_ms = self.clock()
            raise OSError(self.err, os.strerror(self.err))
        return os.fsync(fd)
