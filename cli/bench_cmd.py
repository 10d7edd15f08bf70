"""Commands: bench (speed and memory figures)."""
from __future__ import annotations

import json

import click

from .app import config_options, main


@main.command()
@config_options
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
@click.option("--no-kernels", is_flag=True, help="No effect: the NumPy kernel timings are benchmarks/bench_nn.py.")
@click.option("--updates", default=5, show_default=True, help="Updates timed per figure (median).")
def bench(cfg, as_json, no_kernels, updates):
    """Measure model sizes, update and policy-step times, simulator speed and peak memory.

    Set OPENBLAS_NUM_THREADS=1 for one-core figures (the Pi learner's budget).

    \b
    Examples:
      OPENBLAS_NUM_THREADS=1 tracker-lite bench --json
      tracker-lite bench --preset debug
    """
    from tracker_lite.bench import format_bench, run_bench
    res = run_bench(cfg, updates=updates)
    click.echo(json.dumps(res, indent=1) if as_json else format_bench(res))
