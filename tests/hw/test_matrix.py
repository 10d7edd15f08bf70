"""Every row of the fault matrix (reference/reliability.md section 9): its promised outcome and time bound.

The checks live in tests/hw/faults.py (link, firmware, timing rows) and tests/hw/faults_data.py
(storage, learning, input rows); each asserts its row's outcome, who vented and the data kept,
and returns its figures; here the time to vented is also held against the row's bound.
`python -m tests.fault_report` prints the same rows as a table.
"""
from __future__ import annotations

import time
import warnings

import pytest

from devices import DEVICE_ROWS, use_device
import faults
from faults import ALL_ROWS, rows

ROW_IDS = list(rows())
# every row against the Python emulator; the device-side rows also against the C firmware (firmware/)
ROW_DEVICES = [pytest.param(r, "python", id=r) for r in ROW_IDS] + \
    [pytest.param(r, "c", id=f"{r}-c") for r in ROW_IDS if r in DEVICE_ROWS]


def test_rows_are_the_reference_rows_in_order():
    assert len(ALL_ROWS) == 45 and len(set(ALL_ROWS)) == 45
    assert ROW_IDS == list(ALL_ROWS)


@pytest.mark.parametrize("row,device_kind", ROW_DEVICES)
def test_row(row, device_kind):
    for attempt in range(3):
        faults.STALLS.clear()
        try:
            with use_device(device_kind):
                out = rows()[row]()
            break
        except AssertionError:
            # only a failure that came with a starved host (the device's watchdog fired on a gap the host left)
            # is run again; any other failure, or a third one, stands
            if not faults.STALLS or attempt == 2:
                raise
            warnings.warn(f"{row}: run again: {faults.STALLS[0]}")
    for r in out if isinstance(out, list) else [out]:
        assert r.row == row
        r.check_bound()


def test_the_wall_clock_check_sees_every_spelling():
    """T3's source check must fail on each way of reading the wall clock, not only 'time.time('."""
    from faults import wall_clock_uses
    for src in ("import time\nx = time.time()\n", "from time import time\nx = time()\n",
                "import time as t\nx = t.time_ns()\n", "from time import time as now\nx = now()\n",
                "import datetime\nx = datetime.datetime.now()\n"):
        assert wall_clock_uses(src), src
    assert not wall_clock_uses("import time\nx = time.monotonic()\nfrom time import monotonic\n")


def test_a_starved_host_is_told_apart_from_the_fault_under_test():
    """The retry in test_row needs evidence: a host that stops sending past the watchdog is recorded; a clean
    run, or a fault the host drops without a vent (a truncated frame), is not."""
    from faults import ACTION, drive
    from tracker_lite.hw import protocol as P

    faults.STALLS.clear()
    d = drive(policy=lambda k, obs: (time.sleep(0.4) if k == 8 else None) or ACTION, steps=12)
    assert d.reason is not None and faults.STALLS and "watchdog fired" in faults.STALLS[0]

    telem = P.encode(P.Telem(1, 1, 0, 0, (0,), (0, 0)), 9)
    for inject in (None, lambda emu, env, safe: emu.write_raw(telem[:len(telem) // 2])):
        faults.STALLS.clear()
        d = drive(inject)
        assert d.reason is None and not faults.STALLS
