"""Command: tune-pid (the PID's gains on the simulator or on the rig); the tuned PID beside Tracker in eval."""
from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path

import click
import numpy as np

from tracker_lite.config import save_config
from tracker_lite.control import GAINS_FILE, shipped_gains_path
from tracker_lite.control.tune import TuningStopped, same_fitting, tune_pid
from tracker_lite.control.tune_rig import KP_PER_KFF, PLANT_FIT, resumable, tune_relay
from tracker_lite.envs.safety import SafeStateError, SafetyWrapper
from tracker_lite.files import atomic_write_json
from tracker_lite.hw.factory import make_env_for
from tracker_lite.run.driver import run_episode
from tracker_lite.run.evaluate import evaluate_suite, format_table

from .app import config_options, main, port_option, runs_root, sim_options
from .users_cmd import user_eval_config, user_option, user_runs


def _status(msg: str) -> None:
    click.echo(msg, err=True)


def user_gains_dir(user: str) -> Path:
    """Where `tune-pid --user NAME` keeps NAME's gains (runs/NAME/pid_gains.json), read by play and eval."""
    return user_runs(user)


def _read_record(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def gains_origin(rec: dict | None, path: Path, shipped: bool) -> str:
    """Which gains a PID runs with, in words: tuned on the rig for a user, tuned offline, or the shipped fallback."""
    if rec is None:
        return f"unreadable gains file {path} (built-in defaults)"
    if shipped:
        return f"the shipped fallback gains ({path}), tuned offline for the preset, not for this person"
    fit = rec.get("fitting") or {}
    who = f"user {fit['user']}" if fit.get("user") else f"participant {fit.get('participant', '?')}"
    method = rec.get("method", "sweep")
    where = rec.get("tuned_on") or ("simulator" if method == "sweep" else None)
    when = f", {rec['made_at']}" if rec.get("made_at") else ""
    if where == "rig":
        how = f"tuned on the rig for {who} ({method}, {rec.get('rig_s_used', 0):.0f} s of rig time{when})"
    elif where == "simulator":
        how = f"tuned offline on the simulator for {who} ({method}{when})"
    else:
        how = f"tuned for {who} by the {method} procedure (rig or simulator: the file does not say{when})"
    return f"{how}: {path}" + ("" if rec.get("complete", True) else " (stopped early: the best gains found so far)")


def pid_gains_dir(cfg, user: str | None, from_run) -> str | None:
    """The folder whose pid_gains.json a PID should use: --from-run, else the user's; None: the shipped gains.

    Says on stderr which gains those are (tuned on the rig for the user, tuned offline, or the shipped fallback),
    names a user's missing gains file with the command that makes it, and notes gains tuned for another plant,
    participant or fitting.
    """
    mine = user_gains_dir(user) / GAINS_FILE if user is not None else None
    if from_run is not None:
        d = Path(from_run)
    elif mine is not None and mine.is_file():
        d = user_gains_dir(user)
    else:
        d = None
    shipped = d is None or not (d / GAINS_FILE).is_file()
    path = shipped_gains_path(cfg) if shipped else d / GAINS_FILE
    if shipped and mine is not None and not mine.is_file():
        _status(f"note: no PID gains tuned for {user} ({mine} does not exist); make them with "
                f"`tracker-lite tune-pid --user {user} --port PORT` on the rig (or `tracker-lite tune-pid --user "
                f"{user} --method relay` on the simulator)")
    rec = _read_record(path)
    _status(f"PID gains: {gains_origin(rec, path, shipped)}")
    if rec is not None and not same_fitting(rec, cfg):
        how = f"tracker-lite tune-pid --user {user}" if user else (
            f"tracker-lite tune-pid --preset {cfg.env.preset} --participant {cfg.env.participant}"
            + (f" --reattach {cfg.env.reattach_seed}" if cfg.env.reattach_seed >= 0 else ""))
        _status(f"note: the PID gains in {path} were tuned for another plant, participant or fitting; "
                f"run `{how}` for a PID tuned for this one")
    return None if d is None else str(d)


def with_baseline(res: dict, cfg, suite: str, user: str | None, from_run, port, seed: int, only, limit_steps) -> dict:
    """`res` (a policy's eval) with the tuned PID's eval on the same trajectories and seeds, and the ratio."""
    gains_dir = pid_gains_dir(cfg, user, from_run if from_run and (Path(from_run) / "pid_gains.json").is_file() else None)
    base = evaluate_suite(cfg, "pid", suite, seed=seed, port=port, only=only, limit_steps=limit_steps,
                          controller_run_dir=gains_dir)
    base["controller"] = "tuned PID"
    base["gains_from"] = str(Path(gains_dir) / "pid_gains.json") if gains_dir else "shipped"
    return dict(res, baseline=base, ratio_to_baseline=res["mean"] / base["mean"] if base["mean"] > 0 else None)


def format_with_baseline(res: dict) -> str:
    """The eval table with the tuned PID's column and the headline ratio."""
    base = res["baseline"]
    text = format_table([res, base])
    text += (f"\n\n{res['controller']} / tuned PID: {res['ratio_to_baseline']:.2f} "
             f"(mean MSE {res['mean']:.3g} vs {base['mean']:.3g} deg^2; PID gains: {base['gains_from']})")
    if res.get("types") and base.get("types"):
        text += "; per type: " + ", ".join(f"{k} {v / base['types'][k]:.2f}" for k, v in res["types"].items()
                                         if base["types"].get(k))
    return text


RETRY_HINT = ("What to try: acknowledge the safe state and run the same tune-pid with --resume: the search goes on "
              "from the best gains so far within what is left of --minutes, without repeating the experiments "
              "(a sticking joint rests elsewhere each time, and its slip differs); if it stops again the same way, "
              "recalibrate (`tracker-lite calibrate`): a calibrated range that ends near where the joint slips leaves "
              "it no room. A watchdog fault or a CMD refused as \"not armed\" means the host answered the rig "
              "late for 3 periods: give the tuning a less loaded computer")


def method_line(record: dict) -> str:
    """How the gains were found, and on a rig the time it took (device time)."""
    m = record.get("method", "sweep")
    if m == "sweep":
        return "method: Ziegler-Nichols P-only sweep on the simulator, then the search"
    if m == "relay":
        r, n = record["relay"], len(record.get("relay_tries") or [1])
        how = (f"relay test ({r['relay_kpa']:.3g} kPa relay, {n} tr{'y' if n == 1 else 'ies'}: Ku "
               f"{r['ku_kpa_per_deg']:.3g} kPa/deg, Tu {r['tu_s']:.3g} s), start kp min(0.33 Ku, {KP_PER_KFF:g} kff)")
    else:
        sm = record["step_model"]
        how = (f"step tests (no relay cycled): first order plus dead time K {sm['k_deg_per_kpa']:.3g} deg/kPa, "
               f"tau {sm['tau_s']:.2f} s, dead time {sm['theta_s']:.2f} s, SIMC start")
    again = f", resumed {record['resumed']}x after a safe state" if record.get("resumed") else ""
    fit = record.get("plant_fit") or {}
    if fit.get("fit"):
        inc, new = (np.mean([np.inf if x is None else x for x in fit[k]]) if fit[k] else float("nan")
                    for k in ("incumbent_runs", "candidate_runs"))
        then = (f"the search on the rig, then {PLANT_FIT} (fit {fit['fit']['mse_deg2']:.2f} deg^2 over "
                f"{fit['fit']['steps']} logged steps, {fit['host_s']:.0f} s on the host; on the rig "
                f"{len(fit['candidate_runs'])} runs each: {new:.2f} against the rig search's {inc:.2f} deg^2): "
                f"kept the {'plant-fit' if record.get('search') == PLANT_FIT else 'rig search'} gains")
    else:
        then = "the search on the rig" + (f" (no plant fit: {fit['skipped']})" if fit.get("skipped") else "")
    return (f"method: {how}, then {then}; rig time {record.get('rig_s_used', 0):.0f} s of "
            f"{record.get('rig_budget_s', 0):.0f} s{again}")


@main.command("tune-pid")
@config_options
@sim_options
@port_option
@user_option(help="Calibrated user: tune within their limit and range; the gains go to runs/NAME/pid_gains.json, "
                  "which play --controller pid --user NAME and eval use.")
@click.option("--method", type=click.Choice(["sweep", "relay"]), default=None,
              help="sweep: Ziegler-Nichols' P-only sweep to a sustained oscillation, then a timed search (the "
                   "shipped gains; simulator only). relay: a relay test (enlarged within the limit while a sticking "
                   "joint holds still; step tests and the SIMC rule when no relay cycles), then a search bounded by "
                   "--minutes on the rig [default: relay with --port, else sweep].")
@click.option("--minutes", default=5.0, type=click.FloatRange(min=0, min_open=True),
              help="relay: most time on the rig (device time: steps and settling).")
@click.option("--budget-s", default=None, type=click.FloatRange(min=0),
              help="sweep: wall-clock budget of the refinement [default: 120 s, none with --max-evals].")
@click.option("--max-evals", default=None, type=click.IntRange(min=1),
              help="Most evaluations in the refinement (and in the offline search on the fitted plant); given "
                   "alone, it is the only budget, so the result does not depend on the machine's load [default: 400].")
@click.option("--plant-fit/--no-plant-fit", default=True, show_default=True,
              help="relay, finger: fit the finger plant to the rig's logged experiments and episodes, search the "
                   "gains offline on the fitted simulator, and keep them if they beat the rig search's on the rig.")
@click.option("--fit-evals", default=200, show_default=True, type=click.IntRange(min=1),
              help="relay, finger: simulations of the logged episodes the plant fit may spend.")
@click.option("--run-dir", default=None, type=click.Path(file_okay=False),
              help="Where to save pid_gains.json [default: runs/NAME/ with --user, else runs/tune-pid-<timestamp>].")
@click.option("--save-default", is_flag=True,
              help="Also write the gains as the shipped default for this simulator preset.")
@click.option("--resume", is_flag=True,
              help="relay: go on with a tuning a safe state stopped (its gains file, same user and fitting): the "
                   "search continues from its best gains within what is left of --minutes; the experiments are "
                   "not repeated.")
@click.option("--seed", default=0, type=int, help="Simulator seed.")
def tune_pid_cmd(cfg, port, user, method, minutes, budget_s, max_evals, plant_fit, fit_evals, run_dir, save_default,
                 resume, seed):
    """Tune the PID: on the simulator (Ziegler-Nichols sweep) or on the rig (relay test), then a bounded search.

    Saves pid_gains.json (the gains, the experiments and the search history) and prints the gains.
    On the rig (--port) it runs a relay experiment within the user's pressure limit and calibrated
    range, then refines the gains on a 10 s trajectory for at most --minutes; on a finger it then fits
    the simulator's finger to what the rig logged (the rig vented meanwhile), searches the gains offline
    on the fitted plant, and keeps them if they beat the rig search's on a few rig runs. Every command goes
    through the safety supervisor, which vents on any fault. The gains file is rewritten (atomically)
    after every improvement, so a fault or Ctrl-C keeps the best gains found so far.

    \b
    Examples:
      tracker-lite tune-pid --preset manip
      tracker-lite tune-pid --preset finger --save-default
      tracker-lite tune-pid --preset finger --user alice --port /dev/serial/by-id/usb-XX
    """

    method = method or ("relay" if port else "sweep")
    if budget_s is None:                 # an evaluation count alone is a budget that does not depend on load
        budget_s = float("inf") if max_evals is not None else 120.0
    max_evals = 400 if max_evals is None else max_evals
    if method == "sweep" and port:
        raise click.UsageError("--method sweep drives the joint into a sustained oscillation: simulator only; "
                               "on a rig use --method relay (the default with --port)")
    if save_default and (port or user):
        raise click.UsageError("--save-default writes the simulator preset's shipped gains: not with --port or --user")
    if user is not None:
        cfg = user_eval_config(cfg, user)
    if run_dir:
        out = Path(run_dir)
    elif user is not None:
        out = user_gains_dir(user)
    else:
        out = runs_root() / f"tune-pid-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}"
    gains_path = out / GAINS_FILE
    previous = None
    if resume:
        if method != "relay":
            raise click.UsageError("--resume goes on with a relay tuning (--port, or --method relay)")
        previous = _read_record(gains_path)
        where = "rig" if port else "simulator"
        why = resumable(previous) or (
            f"it was tuned on the {previous.get('tuned_on')}, not the {where}" if previous.get("tuned_on") != where
            else None if same_fitting(previous, cfg) else
            "it was tuned for another plant, participant or fitting (recalibrated?)")
        if why is not None:
            raise click.UsageError(f"--resume: {gains_path} cannot be resumed: {why}; run tune-pid without --resume")

    if method == "sweep":
        try:
            record = tune_pid(cfg, lambda: make_env_for(cfg, seed=seed), run_episode, budget_s=budget_s,
                              log=_status, max_evals=max_evals)
            record["tuned_on"] = "simulator"
        except RuntimeError as e:
            raise click.ClickException(str(e)) from None
    else:
        try:
            env = make_env_for(cfg, port=port, seed=seed)
        except (RuntimeError, OSError, ValueError) as e:
            raise click.ClickException(str(e)) from None
        # A rig comes wrapped in the safety supervisor (vents on any exception and Ctrl-C, and at the end);
        # the simulator runs as play and eval run it, so its gains are tuned for the plant they drive.
        scope = env if isinstance(env, SafetyWrapper) else contextlib.nullcontext(env)
        saved = []

        def keep(rec: dict) -> None:
            atomic_write_json(gains_path, rec)
            saved.append(rec)

        _status(f"tuning on {'the rig at ' + port if port else 'the simulator'} for at most {minutes:g} min "
                f"(limit {env.p_limit_kpa:g} kPa, targets {env.angle_range_deg[0]:.1f}..{env.angle_range_deg[1]:.1f} deg)")
        where = "rig" if port else "simulator"
        try:
            with scope:
                record = tune_relay(cfg, env, run_episode, rig_s=60.0 * minutes, log=_status, max_evals=max_evals,
                                    on_progress=lambda rec: keep(dict(rec, tuned_on=where)), resume=previous,
                                    plant_fit=plant_fit, fit_evals=fit_evals)
                record["tuned_on"] = where
        except KeyboardInterrupt:
            raise click.ClickException("interrupted: the muscles were vented" + (
                f"; the best gains so far are in {gains_path}" if saved else "; no gains were found yet")) from None
        except (TuningStopped, SafeStateError, RuntimeError) as e:
            safe = isinstance(e, (TuningStopped, SafeStateError))
            raise click.ClickException(f"tuning stopped: {e}; the muscles were vented" + (
                f"; the best gains so far are in {gains_path}" if saved else "; no gains were found yet")
                + (f". {RETRY_HINT}" if safe else "")) from None
    if user is None:
        save_config(cfg, out)
    atomic_write_json(gains_path, record)
    _status(f"wrote {gains_path}")
    if save_default:
        atomic_write_json(shipped_gains_path(cfg), record)
        _status(f"wrote {shipped_gains_path(cfg)}")
    ref = record["refine"]
    before, after = ("-" if ref[k] is None else f"{ref[k]:.2f}" for k in ("mse_before", "mse_after"))
    _status(f"refinement: mean tuning-set MSE {before} -> {after} deg^2 "
            f"in {ref['evaluations']} evaluations ({ref['stopped_by']})")
    _status(method_line(record))
    if not record.get("complete", True):
        raise click.ClickException(f"tuning stopped by a safe state ({ref['stopped_by']}): the muscles were vented; "
                                   f"the best gains so far are in {gains_path}. {RETRY_HINT}")
    click.echo(json.dumps(record["gains"], indent=2))
