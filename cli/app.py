"""The click group every command hangs on; options shared by several commands live here."""
from __future__ import annotations

import functools
import os
from pathlib import Path

import click

from tracker_lite import __version__
from tracker_lite.config import ConfigError, make_config, parse_set, with_overrides


@click.group(context_settings={"help_option_names": ["-h", "--help"], "show_default": True})
@click.version_option(__version__, "--version", prog_name="tracker-lite")
def main() -> None:
    """tracker-lite: learn a tracking controller for a soft finger exoskeleton (Tracker, in NumPy).

    \b
    Examples:
      tracker-lite train --preset debug          # a whole run on the simulator: about 30 s of CPU
      tracker-lite play trajectories/slow.csv --controller pid
      tracker-lite eval --suite manip --controller pid
      tracker-lite bench
    """


def config_options(fn):
    """--preset and --set key=value, turned into a Config passed as `cfg`."""
    @click.option("--preset", default="default", help="Named config preset (join with '+', e.g. finger+debug).")
    @click.option("--set", "sets", multiple=True, metavar="KEY=VALUE",
                  help="Override one config value, e.g. --set model.deter=64 (repeatable).")
    @functools.wraps(fn)
    def wrapper(*args, preset: str, sets: tuple[str, ...], **kwargs):
        try:
            cfg = make_config(preset, parse_set(sets))
        except ConfigError as e:
            raise click.BadParameter(str(e), param_hint="--preset/--set") from None
        return fn(*args, cfg=cfg, **kwargs)
    return wrapper


def port_option(fn):
    """--port PATH (or TRACKER_LITE_PORT): the rig's serial device; the simulator when absent."""
    return click.option("--port", envvar="TRACKER_LITE_PORT", default=None, metavar="PATH",
                        help="Serial device of the rig (or an emulator pty) speaking the wire protocol of "
                             "docs/protocol.md; simulator if not given.")(fn)


def runs_root() -> Path:
    return Path(os.environ.get("TRACKER_LITE_RUNS", "runs"))


def sim_options(fn):
    """--participant NAME and --reattach SEED (the simulated person and re-fitting), applied to `cfg`.

    Goes below `config_options` (it receives the built `cfg`).
    """
    @click.option("--participant", default=None, metavar="NAME",
                  help="Simulated person: nominal, p1, p2, p3, random<N> [default: the preset's].")
    @click.option("--reattach", type=int, default=None, metavar="SEED",
                  help="Simulated re-attachment (glove off and on again) with this seed.")
    @functools.wraps(fn)
    def wrapper(*args, cfg, participant, reattach, **kwargs):
        over = {}
        if participant is not None:
            over["env.participant"] = participant
        if reattach is not None:
            over["env.reattach_seed"] = reattach
        click.get_current_context().meta["sim_overrides"] = over     # re-applied over a --user profile
        try:
            cfg = with_overrides(cfg, over) if over else cfg
        except ConfigError as e:
            raise click.BadParameter(str(e), param_hint="--participant/--reattach") from None
        return fn(*args, cfg=cfg, **kwargs)
    return wrapper
