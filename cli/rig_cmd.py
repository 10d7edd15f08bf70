"""Commands: emulate (the simulator behind a pty, speaking docs/protocol.md) and ports (serial devices)."""
from __future__ import annotations

import glob
import os
import signal
import subprocess
import time

import click
from serial.tools import list_ports

from tracker_lite.config import ConfigError, make_config
from tracker_lite.envs.safety import sigterm_as_interrupt
from tracker_lite.hw.emulator import Emulator, make_plant

from .app import main


def _status(msg: str) -> None:
    click.echo(msg, err=True)


@main.command()
@click.option("--preset", type=click.Choice(["manip", "finger"]), default="manip",
              help="Simulated rig: the 2-link manipulandum or a human finger (MCP).")
@click.option("--participant", default=None, metavar="NAME",
              help="Simulated person: nominal, p1, p2, p3, random<N> [default: the preset's].")
@click.option("--reattach", type=int, default=None, metavar="SEED", help="Re-attachment perturbation seed.")
@click.option("--speed", type=click.FloatRange(min=0.01, max=100.0), default=1.0,
              help="Device time runs this many times faster than wall time (for quick tests).")
@click.option("--fault", type=click.Choice(["none", "bitflip", "garbage", "stall", "silent", "reset"]),
              default="none", help="Fault to inject (stall/silent/reset start --fault-after s after the first ARM).")
@click.option("--fault-after", type=click.FloatRange(min=0.0), default=5.0,
              help="Device seconds after the first ARM at which stall / silent / reset begin.")
@click.option("--p-ceiling", type=click.FloatRange(min=1.0, max=500.0), default=400.0,
              help="The emulated firmware's pressure ceiling per muscle (kPa).")
@click.option("--seed", type=int, default=0, help="Simulator and emulator seed.")
@click.option("--link", "link_path", type=click.Path(dir_okay=False), default=None,
              help="Also create a symlink at this path to the pty (a stable name for --port).")
@click.option("--duration", type=click.FloatRange(min=0.0), default=None,
              help="Stop after this many wall seconds [default: run until Ctrl-C].")
@click.option("--firmware", "firmware_path", type=click.Path(exists=True, dir_okay=False), default=None,
              metavar="PATH", help="Run the C reference firmware's host build instead (firmware/build/fw_host, "
              "built by `make -C firmware`): the firmware's own code on the pty, with a simple plant.")
def emulate(preset, participant, reattach, speed, fault, fault_after, p_ceiling, seed, link_path, duration,
            firmware_path):
    """Run the simulator behind a pseudo-terminal that speaks docs/protocol.md, like a real rig.

    Prints the device path (to stdout) to pass as --port to play, train, calibrate, finetune.
    The emulator boots vented, answers PING with HELLO, enforces ARM limits, the 300 ms
    watchdog and each CMD's ttl, and NACKs what a rig would refuse.

    \b
    Examples:
      tracker-lite emulate --speed 5                 # prints e.g. /dev/pts/3
      tracker-lite play trajectories/slow.csv --port /dev/pts/3 --controller pid
      tracker-lite emulate --preset finger --participant p2 --fault bitflip --link /tmp/finger-rig
      make -C firmware && tracker-lite emulate --firmware firmware/build/fw_host --link /tmp/c-rig
    """

    sigterm_as_interrupt()                 # kill / systemd stop: clean up the pty and the --link like Ctrl-C
    if firmware_path is not None:
        if participant is not None or reattach is not None or fault != "none" or preset != "manip":
            raise click.UsageError("--firmware runs the firmware's host build with its own simple plant: "
                                   "--preset, --participant, --reattach and --fault do not apply; drop them")
        _emulate_firmware(firmware_path, speed, p_ceiling, seed, link_path, duration)
        return

    # The plant accepts what the firmware would pass (up to its ceiling); the host's user limit
    # (env.p_limit_kpa of the host's own config) is enforced by the host and by ARM.
    overrides = {"env.p_limit_kpa": p_ceiling}
    if participant is not None:
        overrides["env.participant"] = participant
    if reattach is not None:
        overrides["env.reattach_seed"] = reattach
    try:
        cfg = make_config("finger" if preset == "finger" else "default", overrides)
        plant = make_plant(cfg.env, seed)
    except (ConfigError, ValueError) as e:
        raise click.ClickException(str(e)) from None
    emu = Emulator(plant, speed=speed, fault=fault, fault_after_s=fault_after, seed=seed,
                   p_ceiling_kpa=p_ceiling, log=_status)
    try:
        _make_link(link_path, emu.path)
        click.echo(emu.path)
        _status(f"emulating a {preset} rig ({cfg.env.participant}) at {emu.path}"
                f"{' -> ' + link_path if link_path else ''}: speed x{speed:g}, fault {fault}. Ctrl-C to stop.")
        emu.start()
        end = None if duration is None else time.monotonic() + duration
        while end is None or time.monotonic() < end:
            time.sleep(0.2)
    except KeyboardInterrupt:
        pass
    finally:
        emu.close()
        if link_path and os.path.islink(link_path):
            os.unlink(link_path)
        _status(f"emulator stopped: received {emu.decoder.counts['ok']} valid frames, "
                f"dropped {emu.decoder.dropped}")


def _make_link(link_path: str | None, target: str) -> None:
    if not link_path:
        return
    if os.path.lexists(link_path):
        if not os.path.islink(link_path):
            raise click.ClickException(f"--link {link_path}: exists and is not a symlink; choose another path")
        os.unlink(link_path)
    os.symlink(target, link_path)


def _emulate_firmware(path: str, speed: float, p_ceiling: float, seed: int, link_path: str | None,
                      duration: float | None) -> None:
    """The firmware's host build as a child process (never imported or linked): it prints "PTY <path>"."""
    try:
        proc = subprocess.Popen([os.path.abspath(path), "--speed", repr(speed), "--seed", str(seed),
                                 "--p-ceiling-kpa", repr(p_ceiling)], stdout=subprocess.PIPE, text=True)
    except OSError as e:
        raise click.ClickException(f"--firmware {path}: cannot run it ({e}); build it with `make -C firmware`")
    try:
        first = (proc.stdout.readline() or "").split()
        if len(first) != 2 or first[0] != "PTY":
            raise click.ClickException(f"--firmware {path}: not the firmware's host build (it printed {first!r}, "
                                       "not 'PTY <path>'); build firmware/build/fw_host with `make -C firmware`")
        pty = first[1]
        _make_link(link_path, pty)
        click.echo(pty)
        _status(f"firmware {path} at {pty}{' -> ' + link_path if link_path else ''}: speed x{speed:g}. "
                "Ctrl-C to stop.")
        end = None if duration is None else time.monotonic() + duration
        while (end is None or time.monotonic() < end) and proc.poll() is None:
            time.sleep(0.2)
        if proc.poll() is not None:
            raise click.ClickException(f"the firmware's host build exited ({proc.returncode})")
    except KeyboardInterrupt:
        pass
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if link_path and os.path.islink(link_path):
            os.unlink(link_path)
        _status("emulator stopped (firmware host build)")


def candidate_ports() -> list[tuple[str, str]]:
    """(path, description) of serial devices: /dev/serial/by-id links first, then the rest."""
    out, seen = [], set()
    for link in sorted(glob.glob("/dev/serial/by-id/*")):
        target = os.path.realpath(link)
        out.append((link, f"-> {target} (stable name: use this)"))
        seen.add(target)
    try:
        ports = sorted(list_ports.comports(), key=lambda p: p.device)
    except Exception:  # noqa: BLE001 - listing is best effort
        ports = []
    for p in ports:
        if os.path.realpath(p.device) in seen:
            continue
        desc = " ".join(x for x in (p.description, p.hwid) if x and x != "n/a")
        out.append((p.device, desc or "serial device"))
    return out


@main.command()
def ports():
    """List candidate serial devices for --port (stable /dev/serial/by-id paths first).

    \b
    Examples:
      tracker-lite ports
      export TRACKER_LITE_PORT=/dev/serial/by-id/usb-Espressif_USB_JTAG_serial_debug_unit_XX:XX-if00
    """
    found = candidate_ports()
    if not found:
        _status("no serial devices found: is the rig plugged in (and are you in the dialout group)? "
                "For a device without hardware, run `tracker-lite emulate`.")
    for path, desc in found:
        click.echo(f"{path}\t{desc}")
    env = os.environ.get("TRACKER_LITE_PORT")
    if env:
        _status(f"TRACKER_LITE_PORT={env}{'' if os.path.exists(env) else ' (does not exist now)'}")
