"""Commands: train (Tracker on the simulator or the rig)."""
from __future__ import annotations

import math
import shutil
import time
from pathlib import Path

import click

from tracker_lite.config import CONTROLLERS, ConfigError, load_config, make_config, with_overrides
from tracker_lite.control import GAINS_FILE
from tracker_lite.envs.safety import sigterm_as_interrupt
from tracker_lite.files import StorageError
from tracker_lite.hw.factory import make_env_for
from tracker_lite.hw.serial_link import LinkError
from tracker_lite.run.evaluate import format_table
from tracker_lite.run.runtime import ThreadFailed, train_threaded
from tracker_lite.run.train_loop import train as run_train
from tracker_lite.users.finetune import checkpoint_steps

from .app import config_options, main, port_option, runs_root
from .endings import end, interrupted, stopped_line
from .users_cmd import check_user_fitting, config_for_user, user_option, user_runs


@main.command()
@config_options
@port_option
@click.option("--steps", type=click.IntRange(min=1), default=None,
              help="Environment steps to train for [default: the preset's train.steps].")
@click.option("--minutes", type=click.FloatRange(min=0, min_open=True), default=None,
              help="Stop after this much wall-clock time.")
@click.option("--run-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="Run directory [default: runs/train-<timestamp>].")
@click.option("--seed", type=int, default=None, help="Seed of the run [default: the preset's train.seed].")
@click.option("--resume", is_flag=True, help="Continue the run in --run-dir from its last checkpoint and replay.")
@click.option("--participant", default=None, help="Simulated person (nominal, p1, p2, p3, random<N>).")
@click.option("--reattach", type=int, default=None, metavar="SEED", help="Simulated re-attachment (mount) seed.")
@user_option()
@click.option("--realtime", is_flag=True,
              help="Threaded collector/learner runtime with the simulator paced at its 100 ms clock "
                   "(--port always uses it).")
@click.option("--speed", type=click.FloatRange(min=0.01), default=1.0,
              help="With --realtime: simulator clock speed-up (1 = real time).")
@click.option("--controller", type=click.Choice(CONTROLLERS), default=None,
              help="What the actor learns: tracker (the paper: the command itself) or tracker+pid (a bounded "
                   "residual on the tuned PID: the user's runs/NAME/pid_gains.json with --user, else the "
                   "preset's shipped gains) [default: the preset's ac.controller].")
def train(cfg, port, steps, minutes, run_dir, seed, resume, participant, realtime, speed, reattach, user, controller):
    """Train Tracker (world model + actor-critic in imagination) and save the policy.

    Trains on the built-in simulator unless --port names the rig. Writes config.json,
    metrics.jsonl, episodes/, checkpoints/ and snapshot.npz into the run directory and
    prints the final evaluation on the preset's suite (MSE, deg^2), measured where it trained.
    The simulator evaluates every train.eval_every env steps; a rig (--port) at the end only,
    unless --set train.rig_eval_every=N (default 0) evaluates on the rig every N env steps,
    between training episodes, with eval --port's settle and re-arm.

    \b
    Examples:
      tracker-lite train --preset debug
      tracker-lite train --steps 24000 --seed 1 --run-dir runs/manip-s1
      tracker-lite train --preset finger --participant p1 --minutes 60
      tracker-lite train --run-dir runs/manip-s1 --resume
      tracker-lite train --realtime --minutes 10          # collector and learner threads
      tracker-lite train --preset finger --user alice     # alice's profile; runs/alice/
    """

    over = {}
    if controller is not None:
        over["ac.controller"] = controller
    if steps is not None:
        over["train.steps"] = steps
    if seed is not None:
        over["train.seed"] = seed
    if participant is not None:
        over["env.participant"] = participant
    if reattach is not None:
        over["env.reattach_seed"] = reattach
    if user is not None and not resume:
        cfg = config_for_user(cfg, user)        # the profile's limits, zero offset, range (users_cmd.py)
    if resume:
        if run_dir is None or not (run_dir / "config.json").is_file():
            raise click.UsageError("--resume needs --run-dir pointing at an existing run (with config.json)")
        try:
            cfg = load_config(run_dir / "config.json")
        except ConfigError as e:
            raise click.ClickException(str(e)) from None
    try:
        cfg = with_overrides(cfg, over)
    except ConfigError as e:
        raise click.BadParameter(str(e)) from None
    _check_trains(cfg)
    if user is not None and not resume and port is None:
        check_user_fitting(cfg, user)          # the profile's zero offset belongs to the simulated fitting
    if port is None:                           # the simulator refuses what the config cannot know (participant names)
        try:
            make_env_for(cfg, port=None, seed=cfg.train.seed)
        except (ValueError, OSError) as e:
            raise click.ClickException(str(e)) from None
    if run_dir is None:
        run_dir = (user_runs(user) if user else runs_root()) / f"train-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}"
    click.echo(f"training {cfg.preset} preset ({cfg.env.preset}, participant {cfg.env.participant}) for "
               f"{cfg.train.steps} env steps, seed {cfg.train.seed} -> {run_dir}", err=True)
    fresh = not resume and not run_dir.exists()
    if fresh and user is not None and cfg.ac.controller == "tracker+pid":
        _user_pid_base(user, run_dir)
    sigterm_as_interrupt()                     # kill / systemd stop ends a training as Ctrl-C does: 130
    try:
        if realtime or port is not None:
            summary = train_threaded(cfg, run_dir, resume=resume, port=port, minutes=minutes, speed=speed)
        else:
            summary = run_train(cfg, run_dir, resume=resume, minutes=minutes)
    except RuntimeError as e:
        if not isinstance(e, (ThreadFailed, LinkError)):
            raise
        if fresh and isinstance(e, LinkError):
            _drop_stub(run_dir)
        raise click.ClickException(str(e)) from None
    except StorageError as e:              # disk full or read-only: the previous files were kept (files.py)
        raise click.ClickException(f"{e}; the data and checkpoints written before are in {run_dir} "
                                   "(free some space, then resume with --resume)") from None
    except KeyboardInterrupt:                  # vented already (the collector, the safety wrapper)
        done = checkpoint_steps(run_dir)
        interrupted(f"{'stopped by interrupted' if done is None else stopped_line('interrupted', done, cfg.train.steps)}"
                    f"; data and a checkpoint are in {run_dir} (resume with --resume)")
    if summary.get("stopped_by"):
        click.echo(stopped_line(summary["stopped_by"], summary["steps_completed"], summary["steps_planned"]))
    if summary["eval_mse_mean"] is None:
        click.echo(f"env steps {summary['env_steps']}, updates {summary['updates']}; no evaluation: measured "
                   f"{summary['eval']['measured']}; run: {run_dir} (--resume continues it)")
    else:
        click.echo(format_table(summary["eval"]))
        click.echo(f"env steps {summary['env_steps']}, updates {summary['updates']}, wall {summary['wall_s'] / 60:.1f} "
                   f"min; eval MSE {summary['eval_mse_mean']:.1f} +/- {summary['eval_mse_std']:.1f} deg^2 measured "
                   f"{summary['eval'].get('measured', 'on the simulator')}; run: {run_dir}")
    if "timing" in summary:
        t = summary["timing"]
        click.echo(f"control loop: latency median {t['median_ms']:.2f} ms, p99 {t['p99_ms']:.2f} ms, max "
                   f"{t['max_ms']:.2f} ms over {t['n']} steps, {t['missed']} missed periods; train ratio reached "
                   f"{summary['ratio_reached'] or 0:.3f} (cap {cfg.train.train_ratio:g})")
    end(summary.get("stopped_by"))


def first_update_steps(tc) -> int | None:
    """Env steps after which a run has made its first update: the prefill, then 1 / train_ratio steps (None: never)."""
    return None if tc.train_ratio <= 0 else tc.prefill_steps + math.ceil(1.0 / tc.train_ratio)


def _check_trains(cfg) -> None:
    """Refuse a run that would end before its first update: it would save no policy and say nothing."""
    tc, need = cfg.train, first_update_steps(cfg.train)
    if need is None:
        raise click.BadParameter("train.train_ratio is 0: the run would never update; give a ratio above 0",
                                 param_hint="--set train.train_ratio")
    if tc.steps < need:
        raise click.BadParameter(
            f"{tc.steps} env steps train nothing: the {cfg.preset} preset collects {tc.prefill_steps} prefill steps "
            f"before its first update, then {tc.train_ratio:g} updates per env step; give --steps "
            f"{need} or more (the preset's own is {make_config(cfg.preset).train.steps})", param_hint="--steps")


def _user_pid_base(user: str, run_dir: Path) -> None:
    """A tracker+pid run of a user learns its residual on the user's tuned PID (runs/NAME/pid_gains.json): copy it in.

    Without one the run falls back to the preset's shipped gains (run/controllers.py, residual_base), and says so.
    """
    src = user_runs(user) / GAINS_FILE
    if src.is_file():
        run_dir.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, run_dir / GAINS_FILE)
    else:
        click.echo(f"note: {src} does not exist: the residual learns on the preset's shipped PID gains; "
                   f"run `tracker-lite tune-pid --user {user}` first for a PID tuned for {user}", err=True)


def _drop_stub(run_dir: Path) -> None:
    """Remove a run folder this command made if the rig never answered: only its config.json, no data."""
    files = [p for p in run_dir.rglob("*") if p.is_file()] if run_dir.is_dir() else []
    if all(p.name == "config.json" for p in files):
        shutil.rmtree(run_dir, ignore_errors=True)
