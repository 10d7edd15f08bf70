"""Print the fault matrix (reference/reliability.md section 9) as a Markdown table.

    python -m tests.fault_report            # every row
    python -m tests.fault_report L9 F4      # some rows

Each row runs the check tests/hw/test_matrix.py runs (emulated rigs over real pseudo-terminals,
files in temporary folders, learner updates, input files); a row whose check fails prints FAIL
and the reason. "ms to safe" is device time from the injection to the first moment the muscles
went to exhaust, as the emulated firmware recorded it, against the row's bound.
"""
from __future__ import annotations

import os
import sys
import traceback
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent / "hw"))
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import faults  # noqa: E402  (tests/hw is not a package)


def _cell(text: str, width: int = 110) -> str:
    text = " ".join(str(text).split()).replace("|", "/")
    return text if len(text) <= width else text[:width - 3] + "..."


def main(argv: list[str]) -> int:
    checks = faults.rows()
    wanted = argv or faults.ALL_ROWS
    print("| row | fault | outcome | who vented | ms to safe (bound) | data kept | message |")
    print("|---|---|---|---|---|---|---|")
    failed = 0
    for rid in wanted:
        if rid not in checks:
            print(f"| {rid} | - | NOT TESTED | - | - | - | - |")
            failed += 1
            continue
        try:
            out = checks[rid]()
        except Exception as e:  # noqa: BLE001 - a failing row is reported, the others still run
            failed += 1
            where = traceback.extract_tb(e.__traceback__)[-1]
            print(f"| {rid} | - | FAIL: {_cell(repr(e), 160)} (line {where.lineno}) | - | - | - | - |")
            continue
        for r in out if isinstance(out, list) else [out]:
            ms = "-" if r.ms_to_safe is None else f"{r.ms_to_safe:.0f}"
            if r.bound_ms is not None:
                ms += f" (<= {r.bound_ms:.0f})"
            print(f"| {r.row} | {_cell(r.fault, 60)} | {_cell(r.outcome)} | {_cell(r.vented_by, 60)} | {ms} | "
                  f"{_cell(r.kept, 40)} | {_cell(r.message, 90)} |")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
