"""Yield points: where a helper thread of the control process steps aside while the control thread acts.

The learner runs in its own process (run/learner_proc.py). In the collector's process the snapshot watcher
loads each new policy, running the model's code, and shares one GIL with the control thread (run/runtime.py
binds it here). When the OS preempts a thread that holds the GIL (two cores, other work on them), a just-woken
control thread waits for it until that thread runs again: milliseconds, whatever the switch interval. So the
control thread closes the gate shortly before an observation is due and opens it once the command has left;
the model's loops call `point()` once per step and, on the bound thread while the gate is closed, wait there,
holding no GIL. Measured on a loaded 2-core machine with a busy learner thread beside a policy stepping every
20 ms: latency p99 8.6-12.3 ms without the gate, 3.1 ms with it.

`point()` does nothing on any thread but the bound one (none in the learner's process), nor while the gate is
open: about 0.1 us.
"""
from __future__ import annotations

import os
import threading
import time


class Gate:
    """Closed by the control thread around its deadline; the bound thread waits at `point()` while closed."""

    def __init__(self) -> None:
        self._open = threading.Event()
        self._open.set()
        self._until = 0.0                         # perf_counter time the gate opens by itself
        self._bound: threading.Thread | None = None
        self._lift = False
        self.waits = 0                            # times the bound thread stepped aside

    def bind(self, thread: threading.Thread | None, lift: bool = False) -> None:
        """The thread that steps aside (the learner); None: nobody does. With `lift`, closing the gate
        also gives that thread SCHED_FIFO priority 1 (below the control thread's) until the gate opens:
        a learner preempted by other processes would otherwise reach its next yield point late, still
        holding the GIL. Where the OS refuses, the thread keeps its normal scheduling."""
        self._bound, self._lift = thread, lift and hasattr(os, "sched_setscheduler")

    def close(self, for_s: float) -> None:
        """Closed until `open()`, or for `for_s` seconds at most: a control thread that goes elsewhere
        with the gate closed (an episode's end, a vent, an error) costs the learner one wait, no more."""
        self._until = time.perf_counter() + for_s
        self._open.clear()
        if self._lift:
            self._schedule(os.SCHED_FIFO, 1)

    def open(self) -> None:
        if self._lift:
            self._schedule(os.SCHED_OTHER, 0)
        self._open.set()

    def _schedule(self, policy: int, priority: int) -> None:
        tid = getattr(self._bound, "native_id", None)
        if tid is None:
            return
        try:
            os.sched_setscheduler(tid, policy, os.sched_param(priority))
        except OSError:                           # no CAP_SYS_NICE, or the thread has ended
            self._lift = False

    def point(self) -> None:
        """On the bound thread while the gate is closed: wait until it opens."""
        if not self._open.is_set() and threading.current_thread() is self._bound:
            left = self._until - time.perf_counter()
            if left > 0:
                self.waits += 1
                self._open.wait(left)


GATE = Gate()


def point() -> None:
    """The learner's yield point (see the module docstring)."""
    GATE.point()
