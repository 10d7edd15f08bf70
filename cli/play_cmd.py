"""Commands: play (one trajectory) and eval (a suite, the paper's table); tune-pid is in tune_cmd.py."""
from __future__ import annotations

import functools
import json
import time
from pathlib import Path

import click
import numpy as np

from tracker_lite.config import ConfigError, make_config, parse_set, save_config
from tracker_lite.envs.params import participant_params
from tracker_lite.envs.tracking import TrackingEnv
from tracker_lite.files import atomic_write_json
from tracker_lite.hw.factory import make_env_for
from tracker_lite.report.episode_log import write_episode_csv, write_episode_svg
from tracker_lite.resources import user_path
from tracker_lite.run.controllers import CONTROLLERS, build_controller, is_learned
from tracker_lite.run.driver import EpisodeInterrupted, run_episode
from tracker_lite.run.evaluate import TYPED, SuiteInterrupted, evaluate_suite, format_table
from tracker_lite.run.policy import policy_run_for
from tracker_lite.run.wm_check import check_run, format_report
from tracker_lite.task.reward import mse
from tracker_lite.task.suites import SUITE_PRESET
from tracker_lite.task.trajectory import TrajectoryError, load_csv

from . import tune_cmd
from .app import config_options, main, port_option, runs_root, sim_options
from .endings import end, frame_of, measured_where, stopped_line
from .tune_cmd import pid_gains_dir
from .users_cmd import user_eval_config, user_option, user_play_setup, user_policy_run


def _status(msg: str) -> None:
    click.echo(msg, err=True)


def _new_run_dir(run_dir: str | None, prefix: str) -> Path:
    if run_dir:
        return Path(run_dir)
    return runs_root() / f"{prefix}-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}"


def policy_run(cfg, controller: str, explicit, port, user, flags: str = "--from-run RUN_DIR") -> str | None:
    """The run a learned controller loads, said on stderr; None for a fixed controller.

    Without a user (cfg.env.user) or an explicit run only runs that belong to no user are candidates; on a
    rig a learned controller runs only a policy the operator named, never the newest by accident.
    """
    if not is_learned(controller):
        return None
    if port and explicit is None and user is None:
        raise click.UsageError(f"on a rig (--port) the {controller!r} controller runs only a policy you name: pass "
                               f"--user NAME (that person's latest policy) or {flags}")
    try:
        run = str(policy_run_for(cfg, explicit))
    except FileNotFoundError as e:
        raise click.ClickException(str(e)) from None
    _status(f"{controller}: policy from {run}")
    return run


def check_participant(cfg, port) -> None:
    """On the simulator, an unknown participant is refused before anything else is said about it."""
    if port is None:
        try:
            participant_params(cfg.env.preset, cfg.env.participant)
        except ValueError as e:
            raise click.BadParameter(str(e), param_hint="--participant") from None


def _controller_choice():
    return click.Choice(sorted(CONTROLLERS))


@main.command()
@click.argument("trajectory", type=click.Path(dir_okay=False))
@click.option("--controller", default="policy",
              help="Controller: policy (the latest trained run, or --from-run), pid, pid-zn.")
@config_options
@port_option
@click.option("--run-dir", default=None, type=click.Path(file_okay=False),
              help="Where to write the log and plot [default: runs/play-<timestamp>].")
@click.option("--from-run", default=None, type=click.Path(exists=True, file_okay=False),
              help="Run directory to load the controller from (PID gains, policy snapshot).")
@click.option("--seed", default=0, type=int, help="Simulator seed.")
@user_option(help="Calibrated user: their profile's limits and range, their latest policy, runs/NAME/.")
@sim_options
def play(trajectory, controller, cfg, port, run_dir, from_run, seed, user):
    """Run a controller over one trajectory CSV; write a CSV log and an SVG plot; print the MSE.

    Runs on the built-in simulator unless --port names the rig's serial device.

    \b
    Examples:
      tracker-lite play trajectories/slow.csv --controller pid --preset finger
      tracker-lite play trajectories/manip/08_sine_slow.csv --run-dir runs/sine
      tracker-lite play trajectories/slow.csv --preset finger --user alice
    """

    trajectory = user_path(trajectory)           # as typed (cwd) first, else the shipped copy
    if not trajectory.is_file():
        raise click.BadParameter(f"{trajectory}: no such file (nor among the shipped trajectories: "
                                 "slow.csv, faster.csv, fast.csv, step.csv, manip/*.csv)", param_hint="TRAJECTORY")
    if user is not None:
        cfg, from_run, run_dir = user_play_setup(cfg, user, controller, from_run, run_dir)
    check_participant(cfg, port)
    if controller in ("pid", "pid-zn"):                 # the user's tuned gains (tune-pid --user), said if not this fitting's
        from_run = pid_gains_dir(cfg, user, from_run)
    loaded = policy_run(cfg, controller, from_run, port, user)
    from_run = loaded or from_run
    try:
        env = make_env_for(cfg, port=port, seed=seed)
    except (RuntimeError, OSError, ValueError) as e:
        raise click.ClickException(str(e)) from None
    try:
        try:
            traj = load_csv(trajectory, getattr(env, "angle_range_deg", None), cfg.task.max_speed_dps,
                            n_joints=int(env.n_joints))
        except TrajectoryError as e:
            raise click.ClickException(str(e)) from None
        if traj.resampled:
            _status(f"{trajectory}: resampled to the 100 ms control period ({traj.n_steps} rows)")
        try:
            ctrl = build_controller(controller, cfg, run_dir=from_run, env=env)
        except (ValueError, FileNotFoundError) as e:
            raise click.ClickException(str(e)) from None
        out = _new_run_dir(run_dir, "play")
        save_config(cfg, out)
        _status(f"playing {traj.name} ({traj.n_steps} steps) with {controller} on "
                f"{'the rig at ' + port if port else 'the simulator'} ...")
        try:
            log = run_episode(TrackingEnv(env, cfg.task), ctrl, traj, seed=seed)
        except EpisodeInterrupted as e:                     # vented already; write what was collected
            log = e.log
    finally:
        close = getattr(env, "close", None)
        if close is not None:
            close()
    log.frame = frame_of(cfg)
    where = measured_where(cfg, port)
    write_episode_csv(log, out / "episode.csv")
    write_episode_svg(log, out / "episode.svg", f"{traj.name}: {controller} ({cfg.env.preset}/{cfg.env.participant})")
    ok = log.steps_completed > 0
    true_mse = _true_mse(log) if ok else None
    gate = getattr(ctrl, "last_gate", None)              # a residual with evidence: how much of it acted here
    atomic_write_json(out / "summary.json", {
        "trajectory": str(trajectory), "controller": controller, "mse": log.mse if ok else None,
        "rmse": log.rmse if ok else None, "max_error": log.max_error if ok else None, "steps": log.n_steps,
        "total_reward": log.total_reward, "seed": seed, "measured": where, "true_angle_mse": true_mse,
        "stopped_by": log.stopped_by, "steps_completed": log.steps_completed, "steps_planned": log.planned_steps,
        "frame": log.frame, "policy_run": loaded, "residual_gate": gate})
    if gate is not None:
        _status(f"residual on this trajectory: {gate:.2f} of it (run/select.py: the evidence of its selection "
                "episodes; 0 is the PID alone)")
    _status(f"wrote {out}/episode.csv, episode.svg, config.json, summary.json")
    if log.stopped_by is not None:
        click.echo(stopped_line(log.stopped_by, log.steps_completed, log.planned_steps))
    if ok:
        part = (f"; partial: {log.steps_completed} of {log.planned_steps} steps" if log.stopped_by is not None else "")
        click.echo(f"MSE {log.mse:.2f} deg^2 (RMSE {log.rmse:.2f} deg, max error {log.max_error:.2f} deg) on "
                   f"{traj.name}, measured {where}{part}")
        if true_mse is not None:
            click.echo(f"true-angle MSE {true_mse:.2f} deg^2 (the simulator's noise-free angle against the same "
                       f"targets{', in the frame of ' + log.frame['user'] if log.frame else ''})")
    else:
        click.echo("no MSE: no step was completed")
    end(log.stopped_by)


def _true_mse(log) -> float | None:
    """MSE of the simulator's true angle against the targets (None on a rig, where it is unknown)."""

    true = log.true_angle_deg[1:]
    return float(mse(true, log.target_deg[1:])) if true.size and np.all(np.isfinite(true)) else None


def suite_config_options(fn):
    """--preset (default: the suite's own preset) and --set, resolved after the suite is known."""
    @click.option("--preset", default=None, help="Config preset [default: manip for --suite manip, finger for finger].")
    @click.option("--set", "sets", multiple=True, metavar="KEY=VALUE", help="Override one config value (repeatable).")
    @functools.wraps(fn)
    def wrapper(*args, preset, sets, suite, **kwargs):
        try:
            cfg = make_config(preset or SUITE_PRESET.get(suite, "default"), parse_set(sets))
        except ConfigError as e:
            raise click.BadParameter(str(e), param_hint="--preset/--set") from None
        return fn(*args, cfg=cfg, suite=suite, **kwargs)
    return wrapper


@main.command("eval")
@click.option("--suite", type=click.Choice(["manip", "finger"]), default=None, help="Evaluation suite.")
@click.option("--controller", default="policy",
              help="Controller: policy (the latest trained run, or --run-dir), pid, pid-zn.")
@click.option("--world-model", "world_model", default=None, type=click.Path(exists=True, file_okay=False),
              metavar="RUN", help="Instead: the world-model check of RUN (open-loop angle RMSE at 1/10/50 steps).")
@suite_config_options
@sim_options
@port_option
@click.option("--run-dir", default=None, type=click.Path(exists=True, file_okay=False),
              help="Run to evaluate: the controller is loaded from it (PID gains, policy snapshot) and "
                   "each episode's CSV, SVG and results.json go to RUN_DIR/eval-<suite>/.")
@click.option("--from-run", default=None, type=click.Path(exists=True, file_okay=False),
              help="Load the controller from this run instead of --run-dir.")
@click.option("--seed", default=0, type=int, help="Simulator seed (trajectory i uses seed + i).")
@click.option("--only", multiple=True, metavar="NAME", help="Evaluate only these trajectories (repeatable).")
@click.option("--limit-steps", default=None, type=click.IntRange(min=2), help="Cut every trajectory to N rows.")
@click.option("--json", "as_json", is_flag=True, help="Print the results as JSON instead of a table.")
@click.option("--by-type", is_flag=True,
              help="Instead of the suite's files: the typed set in the suite's preset and range, two trajectories "
                   "each of steps, holds, slow reaches, ramps and fast sines, with the MSE per type.")
@click.option("--baseline/--no-baseline", default=None,
              help="Beside a learned policy, also evaluate the tuned PID on the same trajectories and seeds "
                   "[default: on the simulator; on a rig only when asked].")
@user_option(help="Calibrated user: their limits, zero offset and range (the suite clipped to it), their latest policy.")
def eval_cmd(suite, controller, world_model, cfg, port, from_run, run_dir, seed, only, limit_steps, as_json, by_type,
             baseline, user):
    """Evaluate a controller on a suite: per-trajectory MSE (deg^2) and mean +/- std.

    With --world-model RUN, check RUN's world model instead (the paper's section VI-C): roll
    the prior forward under the actions actually taken on held-out simulator episodes and
    compare the predicted angle with the measured one, against holding the last angle and a
    linear ARX model; writes RUN/world_model_open_loop.svg. Then, on episodes RUN's policy drives,
    its tracking offset (angle - target) beside the angle error at which its reward head puts the
    optimum: a policy learnt in imagination goes where its head says, so an offset that both show
    is the world model's, not the actor's.

    \b
    Examples:
      tracker-lite eval --suite manip                       # the latest trained policy
      tracker-lite eval --suite manip --controller pid
      tracker-lite eval --suite finger --controller pid --set env.participant=p2 --json
      tracker-lite eval --suite finger --user alice         # alice's latest policy, her range and limits
      tracker-lite eval --suite finger --by-type --from-run runs/p1   # per type, beside the tuned PID
      tracker-lite eval --world-model runs/train-20261213-080000
    """
    if world_model:
        try:
            rep = check_run(Path(world_model), seed=seed + 1234)
        except (FileNotFoundError, ValueError) as e:
            raise click.ClickException(str(e)) from None
        click.echo(json.dumps({k: v for k, v in rep.items() if k != "example"}, indent=2) if as_json else format_report(rep))
        _status(f"wrote {Path(world_model) / 'world_model_open_loop.svg'}")
        return
    if suite is None:
        raise click.UsageError("give --suite manip|finger (or --world-model RUN)")
    if user is not None:
        cfg = user_eval_config(cfg, user)
        if suite != cfg.env.preset:
            raise click.UsageError(f"user {user!r} has a {cfg.env.preset} profile: evaluate them on --suite "
                                   f"{cfg.env.preset}, not {suite}")
        if is_learned(controller) and from_run is None and run_dir is None:
            from_run = str(user_policy_run(user))
    check_participant(cfg, port)
    if controller in ("pid", "pid-zn") and from_run is None:    # the user's tuned gains (tune-pid --user)
        from_run = tune_cmd.pid_gains_dir(cfg, user, run_dir)
    loaded = policy_run(cfg, controller, from_run or run_dir, port, user, "--from-run/--run-dir RUN_DIR")
    suite = TYPED if by_type else suite
    try:
        res = evaluate_suite(cfg, controller, suite, seed=seed, run_dir=run_dir, port=port, only=only,
                             limit_steps=limit_steps, controller_run_dir=loaded or from_run or run_dir)
        if ((port is None if baseline is None else baseline) and controller not in ("pid", "pid-zn")
                and not res.get("stopped_by")):
            res = tune_cmd.with_baseline(res, cfg, suite, user, from_run or run_dir, port, seed, only, limit_steps)
    except SuiteInterrupted as e:                # vented already; results.json holds what was collected
        res = e.results
    except (TrajectoryError, ValueError, RuntimeError, FileNotFoundError) as e:
        raise click.ClickException(str(e)) from None
    if run_dir:                                  # never over the evaluated run's own config.json
        save_config(cfg, Path(run_dir) / f"eval-{suite}")
    res["measured"] = measured_where(cfg, port)
    if as_json:
        click.echo(json.dumps(res, indent=2))
    else:
        click.echo(tune_cmd.format_with_baseline(res) if "baseline" in res else format_table(res))
        click.echo(f"measured {res['measured']}")
    end(res.get("stopped_by"))
