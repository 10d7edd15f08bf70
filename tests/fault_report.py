"""Print the fault matrix as a Markdown table.

    python -m tests.fault_report

Every row runs the same check as tests/hw/test_matrix.py, against emulated rigs over real
pseudo-terminals and in temporary folders; a row whose check fails prints FAIL with the reason.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent / "hw"))

import faults  # noqa: E402  (tests/hw is not a package)


def main() -> None:
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    print("| fault injected at step 5 | safe state | device vented | transitions kept | ms to safe | "
          "dropped | message |")
    print("|---|---|---|---|---|---|---|")
    for name, spec in faults.SCENARIOS.items():
        o = faults.run_scenario(name)
        ok = "ok" if o.reason == spec["expect"] else f"UNEXPECTED (wanted {spec['expect']})"
        vent = {True: "yes", False: "NO", None: "n/a (device gone)"}[o.vented]
        ms = "-" if o.ms_to_safe is None or o.reason is None else f"{o.ms_to_safe:.0f}"
        print(f"| {name} | {o.reason or 'none (ran on)'} {ok} | {vent} | {o.kept} | {ms} | {o.dropped} | "
              f"{o.message[:110]} |")


if __name__ == "__main__":
    main()
