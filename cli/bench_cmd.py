"""Commands: bench (speed and memory figures)."""
from __future__ import annotations

import json
import os

import click

from tracker_lite.bench import run_bench
from tracker_lite.run.budget import pi_budget

from .app import config_options, main


@main.command()
@config_options
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
@click.option("--no-kernels", is_flag=True, help="No effect: the NumPy kernel timings are benchmarks/bench_nn.py.")
@click.option("--updates", default=5, show_default=True, type=click.IntRange(min=1), help="Updates timed per figure (median).")
def bench(cfg, as_json, no_kernels, updates):
    """Measure model sizes, update and policy-step times, simulator speed, peak memory and the Pi budget.

    Set OPENBLAS_NUM_THREADS=1 for one-core figures (the Pi learner's budget). The Pi budget is the
    updates per control step one core sustains: this machine's, and a Pi 4 and a Pi 5 core's by the
    scaling of docs/raspberry-pi.md (x7 and x4 this machine's update time; on a Pi, its own row only).

    \b
    Examples:
      OPENBLAS_NUM_THREADS=1 tracker-lite bench --json
      tracker-lite bench --preset debug
    """
    res = run_bench(cfg, updates=updates)
    if as_json:
        res["pi_budget"] = pi_budget(res["model"]["update_ms"] / 1e3, cfg)
        res["targets"] = {name: {"target": target, "met": met} for name, _, target, met in bench_rows(res, cfg)}
        click.echo(json.dumps(res, indent=1))
    else:
        click.echo(bench_table(res, cfg))


# The budgets a figure is held against, from the rig's clock and the config (the Pi beside the rig):
POLICY_SHARE = 0.1             # the policy's answer within a tenth of the control period (the rest: link, safety)
SIM_MIN_X_REALTIME = 10.0      # simulator training at least 10x faster than the rig's own clock
PEAK_MB = 512.0                # half of a 1 GB Raspberry Pi, the rest for the OS and the collector


def bench_rows(res: dict, cfg) -> list[tuple[str, str, str, bool]]:
    """(figure, measured, target, met) rows: each measured figure beside the budget it must fit."""
    m, period_ms = res["model"], cfg.env.control_period_s * 1e3
    rows = []
    if cfg.train.train_ratio > 0:                # updates per second the learner owes at train_ratio, 10 Hz
        budget = period_ms / cfg.train.train_ratio
        rows.append(("learner update (world model + actor-critic)", f"{m['update_ms']:.1f} ms "
                     f"({m['wm_update_ms']:.1f} + {m['ac_update_ms']:.1f})",
                     f"<= {budget:.0f} ms (train_ratio {cfg.train.train_ratio:g} at {1e3 / period_ms:g} Hz, one core)",
                     m["update_ms"] <= budget))
        for row in pi_budget(m["update_ms"] / 1e3, cfg):
            wait = "" if row["met"] else f"; waiting for it, a training takes {row['wall_factor']:.1f}x its real time"
            rows.append((f"learner updates per control step, {row['core']}",
                         f"{row['updates_per_step']:.2f} ({row['update_ms']:.0f} ms per update{wait})",
                         f">= {row['train_ratio']:g} (train.train_ratio)", row["met"]))
    pol = POLICY_SHARE * period_ms
    rows.append(("policy step (observation in, pressures out)", f"{m['policy_step_ms']:.3f} ms",
                 f"<= {pol:g} ms (a tenth of the {period_ms:g} ms period)", m["policy_step_ms"] <= pol))
    for s in res["simulator"]:
        rows.append((f"simulator step, {s['preset']}", f"{s['step_ms_median']:.3f} ms CPU = {s['x_realtime']:.0f}x real time",
                     f">= {SIM_MIN_X_REALTIME:g}x real time", s["x_realtime"] >= SIM_MIN_X_REALTIME))
    rows.append(("peak memory (resident)", f"{res['peak_rss_mb']:.0f} MB", f"<= {PEAK_MB:g} MB (half a 1 GB Pi)",
                 res["peak_rss_mb"] <= PEAK_MB))
    return rows


def bench_table(res: dict, cfg) -> str:
    """A Markdown table of the figures, each beside its target, under a line on the model measured."""
    m, sz = res["model"], res["model"]["sizes"]
    head = (f"preset {m['preset']}: world model {m['params']['world_model']:,} parameters, actor "
            f"{m['params']['actor']:,}, critic {m['params']['critic']:,} (deter {sz['deter']}, latents {sz['stoch']}, "
            f"hidden {sz['hidden']} x {sz['layers']}; batch {sz['batch']} x {sz['seq_len']}, horizon {sz['horizon']}, "
            f"{sz['start_states']} start states, controller {sz.get('controller', 'tracker')}); medians")
    lines = [head, "", "| figure | measured | target | met |", "|---|---|---|---|"]
    rows = bench_rows(res, cfg)
    lines += [f"| {name} | {value} | {target} | {'yes' if met else 'NO'} |" for name, value, target, met in rows]
    if any("scaled x" in name for name, *_ in rows):
        load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
        lines += ["", f"The Pi rows scale this machine's update by docs/raspberry-pi.md's core speeds, which hold for "
                  f"a quiet x86 development core; the load average here is {load:.1f} (a loaded core makes them low)."]
    return "\n".join(lines)
