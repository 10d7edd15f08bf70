"""How a command ends when it did not finish: its exit status and what it prints.

Exit statuses of every tracker-lite command (README "Exit statuses"):
  0    done
  1    an error (a message says what is wrong)
  2    usage (a bad option or argument)
  3    stopped by a safe state (lost link, silent or reset device, fault bit, angle out of range, ...):
       the muscles were vented, the data collected so far is written, the operator must re-arm
  130  interrupted (Ctrl-C or SIGTERM): vented first, then the data collected so far written
A script can tell a run cut short from a complete one by the status alone; the printed line says
"stopped by <state> after N of M steps" and every MSE over a cut run says it is partial.
"""
from __future__ import annotations

import click

from tracker_lite.run.evaluate import measured_where
from tracker_lite.users.ranges import frame_record

EXIT_SAFE_STATE = 3
EXIT_INTERRUPTED = 130


def exit_status(stopped_by: str | None) -> int:
    """0 for a complete run, else the status of the ending."""
    if stopped_by is None:
        return 0
    return EXIT_INTERRUPTED if stopped_by == "interrupted" else EXIT_SAFE_STATE


def stopped_line(stopped_by: str, done: int, planned: int, what: str = "steps") -> str:
    return f"stopped by {stopped_by} after {done} of {planned} {what}"


def end(stopped_by: str | None) -> None:
    """Leave the command with the status of its ending (nothing for a complete run)."""
    code = exit_status(stopped_by)
    if code:
        click.get_current_context().exit(code)


def interrupted(line: str) -> None:
    """Leave a command that Ctrl-C or SIGTERM cut short (vented already) with status 130 and `line` saying so."""
    click.echo(line)
    click.get_current_context().exit(EXIT_INTERRUPTED)


def frame_of(cfg) -> dict | None:
    """The angle frame of a --user run (zero offset and its source); None without --user."""
    return frame_record(cfg)


__all__ = ["EXIT_INTERRUPTED", "EXIT_SAFE_STATE", "end", "exit_status", "frame_of", "interrupted", "measured_where",
           "stopped_line"]


