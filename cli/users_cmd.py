"""Commands: calibrate (a user's profile) and finetune (after re-fitting); --user helpers for train and play."""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import click
from click.core import ParameterSource

from tracker_lite.config import ConfigError, make_config, parse_set, with_overrides
from tracker_lite.envs import make_env
from tracker_lite.envs.range_gate import GateParams, for_preset
from tracker_lite.envs.safety import SafeStateError, SafetyWrapper, sigterm_as_interrupt
from tracker_lite.files import atomic_write_json, atomic_write_text
from tracker_lite.hw import protocol as P
from tracker_lite.hw.rig_env import open_rig_env
from tracker_lite.run.controllers import is_learned
from tracker_lite.run.policy import latest_run
from tracker_lite.users.calibrate import (CalibrationError, Procedure, build_profile, planned_steps, ramps_svg,
                                          run_procedure, summary_lines)
from tracker_lite.users.finetune import FinetuneInterrupted, check_knobs, finetune as run_finetune, user_runs_dir
from tracker_lite.users.profile import (CONFIG_MAX_KPA, ProfileError, UserNameError, calibration_dir, check_user_name,
                                        inside, load_profile, profile_path, save_profile)
from tracker_lite.users.ranges import apply_profile, check_fitting

from .app import main, port_option
from .endings import end, interrupted, stopped_line


def _status(msg: str) -> None:
    click.echo(msg, err=True)


def _check_user(ctx, param, value):
    """Click callback: refuse a user name that is not a plain identifier before anything touches a file."""
    if value is None:
        return None
    try:
        name = check_user_name(value)
        profile_path(name)                      # its profile and runs may not lead outside (a planted symlink)
        user_runs_dir(name)
        return name
    except UserNameError as e:
        raise click.BadParameter(str(e)) from None


def user_option(required: bool = False, help: str = "Calibrated user (calibration/NAME.json); runs live under runs/NAME/."):
    """--user NAME, checked to be a plain identifier (letters, digits, '-', '_', at most 32)."""
    return click.option("--user", default=None, required=required, metavar="NAME", callback=_check_user,
                        expose_value=True, is_eager=True, help=help)


def load_user_profile(user: str):
    """The user's validated profile, or a ClickException saying what is wrong and how to fix it."""
    try:
        return load_profile(user)
    except (ProfileError, UserNameError) as e:
        raise click.ClickException(str(e)) from None


def profile_preset(profile) -> str:
    """The simulator preset a profile belongs to: the one it was calibrated with (a person's joint: finger)."""
    return str(profile.rig.get("preset") or "finger")


def preset_for_user(cfg, profile):
    """`cfg` on the profile's preset: a finger profile means the finger preset (and suite), simulator or rig.

    Without --preset, the command's default preset gives way to the profile's (its --set overrides kept); an
    explicit --preset that contradicts the profile is refused, naming both."""
    want = profile_preset(profile)
    if cfg.env.preset == want:
        return cfg
    ctx = click.get_current_context()
    src = ctx.get_parameter_source("preset") if "preset" in ctx.params else None
    if src in (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT):
        raise click.UsageError(f"user {profile.user!r} was calibrated on a {want} ({profile.rig.get('kind')}), but "
                               f"--preset {cfg.preset} is a {cfg.env.preset} preset: drop --preset (the profile's "
                               f"{want} preset applies) or give a {want} one, e.g. --preset {want}+debug")
    try:
        cfg = make_config(want, parse_set(ctx.params.get("sets") or ()))
    except ConfigError as e:
        raise click.BadParameter(str(e), param_hint="--set") from None
    _status(f"user {profile.user}: the {want} preset (from the profile)")
    return cfg


def config_for_user(cfg, user: str):
    """`cfg` with the user's profile applied (its preset, limits, zero offset, target range, simulated participant)."""
    profile = load_user_profile(user)
    cfg = preset_for_user(cfg, profile)
    try:
        cfg = apply_profile(cfg, profile)
    except ConfigError as e:
        raise click.ClickException(str(e)) from None
    lims = [float(x) for x in profile.p_limit_kpa]
    if max(lims) - min(lims) > 1e-9:
        _status(f"user {user}: muscle limits flexor {lims[0]:g} / extensor {lims[1]:g} kPa; the smaller, "
                f"{min(lims):g} kPa, applies to both (commands, the safety wrapper and ARM)")
    _status(f"user {user}: limit {cfg.env.p_limit_kpa:g} kPa, zero offset {cfg.env.zero_offset_deg:+.2f} deg, "
            f"targets {cfg.task.angle_min_deg:.1f}..{cfg.task.angle_max_deg:.1f} deg "
            f"(reachable {profile.reachable_range_deg[0]:.1f}..{profile.reachable_range_deg[1]:.1f} deg)")
    return cfg


def user_runs(user: str) -> Path:
    """runs/NAME/ (checked to stay inside the runs root)."""
    return user_runs_dir(user)


def user_policy_run(user: str) -> Path:
    """The user's most recent run with a policy snapshot, or a ClickException."""
    root = user_runs(user)
    found = latest_run(root, user) if root.is_dir() else None
    if found is None:
        raise click.ClickException(f"user {user!r} has no trained policy under {root}/: run "
                                   f"`tracker-lite train --user {user}` (or finetune) first")
    return found


def user_eval_config(cfg, user: str):
    """`cfg` with the user's profile applied; an explicit --participant / --reattach wins over the profile's."""
    cfg = config_for_user(cfg, user)
    over = click.get_current_context().meta.get("sim_overrides") or {}
    if over:
        cfg = with_overrides(cfg, over)
    check_user_fitting(cfg, user)
    return cfg


def check_user_fitting(cfg, user: str) -> None:
    """On the simulator, the run's fitting must be the one the profile's zero offset was measured in."""
    try:
        check_fitting(cfg, load_user_profile(user))
    except ConfigError as e:
        raise click.ClickException(str(e)) from None


def user_play_setup(cfg, user: str, controller: str, from_run, run_dir):
    """play --user: (cfg, from_run, run_dir) using the user's profile, latest policy and runs/NAME/."""
    cfg = user_eval_config(cfg, user)
    if is_learned(controller) and from_run is None:
        from_run = str(user_policy_run(user))
    if run_dir is None:
        run_dir = str(user_runs(user) / f"play-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}")
    return cfg, from_run, run_dir


# ----------------------------------------------------------------------------------- calibrate
def _device_ceiling(cfg, port) -> tuple[float, dict]:
    """The pressure ceiling (kPa) of the simulator or of the rig on `port`, and a description of it."""
    if port is None:
        env = make_env(cfg.env, 0)
        return float(env.params.p_max) / 1e3, {"kind": "simulator", "preset": cfg.env.preset,
                                                "participant": cfg.env.participant,
                                                "reattach_seed": cfg.env.reattach_seed}
    probe = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, p_limit_kpa=1.0))
    rig = open_rig_env(port, probe)
    try:
        h = rig.hello
        return min(P.pressure_from_wire(c) for c in h.p_ceiling), {
            "kind": "rig", "port": str(port), "boot_id": f"0x{h.boot_id:08x}", "fw_version": int(h.fw_version),
            "period_ms": int(h.period_ms), "preset": cfg.env.preset}
    finally:
        rig.close()


def _ask_limit(max_kpa, yes: bool, port, ceiling: float, cfg) -> float:
    top = min(ceiling, CONFIG_MAX_KPA)
    if max_kpa is None:
        default = min(cfg.env.p_limit_kpa, top)
        max_kpa = default if yes else click.prompt(
            f"Pressure limit per muscle for this user, kPa (device ceiling {top:g})", type=float, default=default)
    if not (max_kpa == max_kpa and 0 < max_kpa <= top):
        raise click.ClickException(f"pressure limit {max_kpa:g} kPa: must be > 0 and at most the device ceiling "
                                   f"{top:g} kPa; nothing was moved")
    return float(max_kpa)


@main.command()
@user_option(required=True, help="Whose profile: calibration/NAME.json (letters, digits, '-', '_').")
@port_option
@click.option("--max-kpa", type=float, default=None, help="The user's pressure limit per muscle [asked for].")
@click.option("--yes", is_flag=True, help="Do not ask (simulator; on a rig only with --max-kpa).")
@click.option("--preset", default="finger", help="Config preset (simulator: finger for a person).")
@click.option("--participant", default=None, metavar="NAME", help="Simulated person: nominal, p1, p2, p3, random<N>.")
@click.option("--reattach", type=int, default=None, metavar="SEED", help="Simulated re-attachment (mount) seed.")
@click.option("--rest-deg", type=float, default=None,
              help="Goniometer reading of the vented rest angle at the start (before anything moves): sets the sensor zero offset [default: the sensor's own frame, offset 0].")
@click.option("--angle-min", type=float, default=-30.0, help="Stop the extensor ramp below this angle (deg).")
@click.option("--angle-max", type=float, default=90.0, help="Stop the flexor ramp above this angle (deg).")
@click.option("--seed", type=int, default=0, help="Simulator seed.")
def calibrate(user, port, max_kpa, yes, preset, participant, reattach, rest_deg, angle_min, angle_max, seed):
    """Calibrate a user: rest angle, zero offset, reachable range, limits and hysteresis.

    With both muscles vented it reads the resting angle; then it ramps each muscle slowly, one at a
    time, up to the user's pressure limit (stopping early at the angle limits) and back down. It
    writes calibration/NAME.json atomically (plus NAME-ramps.svg) and prints a summary.

    \b
    Examples:
      tracker-lite calibrate --user alice --participant p2 --yes      # simulator, no prompts
      tracker-lite calibrate --user alice --port /dev/serial/by-id/usb-XX --max-kpa 250
    """


    over = {}
    if participant is not None:
        over["env.participant"] = participant
    if reattach is not None:
        over["env.reattach_seed"] = reattach
    if not angle_min < angle_max:
        raise click.BadParameter("--angle-min must be below --angle-max")
    if yes and port is not None and max_kpa is None:
        raise click.UsageError("on a rig, --yes needs an explicit --max-kpa (the user's pressure limit)")
    try:
        cfg = make_config(preset, over)
        ceiling, rig = _device_ceiling(cfg, port)
    except (ConfigError, ValueError, RuntimeError, OSError) as e:
        raise click.ClickException(str(e)) from None
    limit = _ask_limit(max_kpa, yes, port, ceiling, cfg)
    path = profile_path(user)
    if path.exists() and not yes:
        click.confirm(f"{path} exists: replace it?", abort=True)
    if not yes:
        click.confirm(f"Ramp the flexor, then the extensor, slowly up to {limit:g} kPa (stopping outside "
                      f"{angle_min:g}..{angle_max:g} deg)? Keep the hand relaxed", abort=True)
    cfg = dataclasses.replace(cfg, env=dataclasses.replace(cfg.env, p_limit_kpa=limit))
    stop = (float(angle_min), float(angle_max))
    gate = GateParams()          # the hard range lies 9 deg beyond the stop limits plus the range gate's margin: its cap
    beyond = gate.margin_deg + 9.0     # (kpa_per_deg x room) passes a ramp's 20 kPa steps until 4 deg past a stop limit
    hard = (stop[0] - beyond, stop[1] + beyond)
    try:
        if port is None:
            env = SafetyWrapper(make_env(cfg.env, seed), angle_range_deg=hard)
        else:
            env = SafetyWrapper(open_rig_env(port, cfg, angle_range_deg=stop, safe_range_deg=hard),
                                gate=for_preset(cfg.env.preset))
    except (ValueError, RuntimeError, OSError) as e:
        raise click.ClickException(str(e)) from None
    trace: list = []
    proc = Procedure(limit, stop, rest_deg)
    stopped = None
    try:
        record = run_procedure(env, proc, log=_status, trace=trace)
    except CalibrationError as e:
        if e.safe_state is None:
            raise click.ClickException(f"{e}") from None
        stopped = e.safe_state
    except ValueError as e:
        raise click.ClickException(f"{e}") from None
    except KeyboardInterrupt:                  # Ctrl-C / SIGTERM: vent first (below), then keep what was read
        stopped = "interrupted"
    finally:
        env.vent()
        if port is not None:
            env.close()
    if stopped is not None:
        _write_partial_calibration(user, stopped, trace, planned_steps(proc))
        end(stopped)
    profile = build_profile(user, record, dict(rig, seed=seed) if port is None else rig, ceiling)
    try:
        saved = save_profile(profile)
    except ProfileError as e:
        raise click.ClickException(f"calibration result refused, no profile written: {e}") from None
    svg = atomic_write_text(saved.with_name(f"{user}-ramps.svg"), ramps_svg(profile))
    _status(f"wrote {saved} and {svg}")
    click.echo("\n".join(summary_lines(profile)))


def _write_partial_calibration(user: str, stopped_by: str, trace: list, planned: int) -> None:
    """A stopped calibration writes no profile, only the steps it read (calibration/NAME.partial.json)."""
    path = inside(calibration_dir(), user, ".partial.json")      # names hold no dots: never a profile's name
    atomic_write_json(path, {"user": user, "stopped_by": stopped_by, "steps_completed": len(trace),
                             "steps_planned": planned, "columns": ["t_s", "flexor_kpa", "extensor_kpa", "angle_deg",
                                                                    "velocity_dps", "p_flexor_kpa", "p_extensor_kpa"],
                             "steps": trace, "note": "not a profile: the calibration was cut short; calibrate again"})
    _status(f"no profile written; the {len(trace)} steps read are in {path}")
    click.echo(stopped_line(stopped_by, len(trace), planned, "steps (at most)"))


# ------------------------------------------------------------------------------------ finetune
@main.command()
@user_option(required=True, help="Whose policy to fine-tune (calibration/NAME.json, runs/NAME/).")
@port_option
@click.option("--minutes", type=click.FloatRange(min=0.0, min_open=True), default=None, help="Stop after this long.")
@click.option("--steps", type=click.IntRange(min=1), default=None,
              help="Environment steps of fine-tuning [default: the preset's train.steps, finetune: 9000].")
@click.option("--base", type=click.Path(exists=True, file_okay=False, path_type=Path), default=None,
              help="Run to start from [default: the user's latest run under runs/NAME/].")
@click.option("--preset", default="finetune", help="Preset giving the step budget (finetune: 9000 steps; finetune+debug, finetune+tiny).")
@click.option("--participant", default=None, metavar="NAME", help="Simulated person [default: the profile's].")
@click.option("--reattach", type=int, default=None, metavar="SEED", help="Simulated re-attachment (mount) seed.")
@click.option("--run-dir", type=click.Path(file_okay=False, path_type=Path), default=None,
              help="New run directory [default: runs/NAME/finetune-<time>].")
@click.option("--limit-steps", type=click.IntRange(min=2), default=None, help="Cut evaluation trajectories to N rows.")
@click.option("--eval-repeats", type=click.IntRange(min=1), default=None,
              help="Passes over the evaluation suite before and after; each trajectory's MSE is their mean "
                   "[default: 3 on the simulator, 1 on the rig].")
@click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
              help="Override a fine-tune knob (finetune.this_fitting_share: the share of each batch from the "
                   "new fitting's data; finetune.start_in_this_fitting; finetune.fitting_input: a 0/1 input telling "
                   "the new fitting's data from the earlier ones'; finetune.fitting_gain: with it, the new "
                   "fitting's own action weights; the preset turns these on; model.lr, ac.actor_lr, ac.critic_lr, "
                   "ac.actor_ema, train.lr_final_fraction, train.train_ratio); the rest is the base run's.")
def finetune(user, port, minutes, steps, base, preset, participant, reattach, run_dir, limit_steps, eval_repeats,
             sets):
    """Fine-tune a user's policy after the glove was taken off and put on again.

    Re-measures the sensor zero offset (a short vented rest), resumes the user's latest policy,
    world model and optimiser state in a new run that keeps the earlier replay, trains, and prints
    the MSE on the user's evaluation trajectories before and after.

    \b
    Examples:
      tracker-lite finetune --user alice --minutes 15
      tracker-lite finetune --user p1 --reattach 3 --steps 9000          # simulator re-fitting
    """
    if minutes is not None and steps is not None:
        raise click.UsageError("give --minutes or --steps, not both")
    sigterm_as_interrupt()                     # kill / systemd stop ends a fine-tune as Ctrl-C does: 130
    try:
        knobs = check_knobs(parse_set(sets))
    except ConfigError as e:
        raise click.BadParameter(str(e), param_hint="--set") from None
    try:
        rec = run_finetune(user, preset=preset, steps=steps, minutes=minutes, base=base, port=port,
                           participant=participant, reattach=reattach, run_dir=run_dir,
                           eval_limit_steps=limit_steps, eval_repeats=eval_repeats, overrides=knobs, log=_status)
    except SafeStateError as e:                 # vented; the data and a checkpoint are kept
        click.echo(str(e))
        end(e.reason)
        return
    except (ConfigError, ProfileError, UserNameError, FileNotFoundError, FileExistsError, ValueError,
            RuntimeError) as e:
        raise click.ClickException(str(e)) from None
    except FinetuneInterrupted as e:            # vented already: the same ending as play and train (130)
        at = "stopped by interrupted" if e.done is None else stopped_line("interrupted", e.done, e.planned)
        interrupted(f"{at} during {e.stage}; {e.run_dir} keeps the data and a checkpoint")
        return
    except KeyboardInterrupt:                  # before the new run existed (the re-zero): nothing to keep
        interrupted("stopped by interrupted before fine-tuning began; the profile and the base run are unchanged")
        return
    b, a = rec["before"], rec["after"]
    click.echo(f"user {user}: MSE before fine-tuning {b['mean']:.2f} +/- {b['std']:.2f} deg^2, after "
               f"{a['mean']:.2f} +/- {a['std']:.2f} deg^2, measured {a.get('measured', 'on the simulator')} "
               f"({rec['finetune_env_steps']} env steps; run {rec['run_dir']})")
