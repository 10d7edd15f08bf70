"""Every row of the fault matrix (reference/reliability.md section 9): its promised outcome and time bound.

The checks live in tests/hw/faults.py (link, firmware, timing rows) and tests/hw/faults_data.py
(storage, learning, input rows); each asserts its row's outcome, who vented and the data kept,
and returns its figures; here the time to vented is also held against the row's bound.
`python -m tests.fault_report` prints the same rows as a table.
"""
from __future__ import annotations

import pytest

from devices import DEVICE_ROWS, use_device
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
    with use_device(device_kind):
        out = rows()[row]()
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
