"""README's "One person, day to day" commands, as written, through CliRunner: on the simulator and over the emulator.

The lines are read from README.md itself. On the simulator they run as the README says (drop `--port`, add
`--participant p1`, `calibrate --yes`); over the emulator `$PORT` is its pty and calibrate's questions are answered.
Only step counts are cut, with options the commands have (`--set`, `--steps`, `--limit-steps`). No line names a
preset: the profile's (finger) must apply, and an explicit contradicting --preset is refused."""
from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest
from click.testing import CliRunner

from tracker_lite.cli import main
from tracker_lite.config import make_config
from tracker_lite.envs import make_env
from tracker_lite.hw.emulator import Emulator, EnvPlant

README = Path(__file__).resolve().parents[2] / "README.md"
SHORT = {   # per command: extra options that only cut the step counts
    "train": ["--set", "train.steps=300", "--set", "train.prefill_steps=200", "--set", "train.pretrain_updates=2",
              "--set", "train.batch=4", "--set", "train.seq_len=16", "--set", "env.episode_steps=100"],
    "finetune": ["--steps", "30", "--limit-steps", "20", "--eval-repeats", "1"],
    "eval": ["--limit-steps", "30"],
}


def readme_lines() -> list[list[str]]:
    text = README.read_text(encoding="utf-8")
    block = text.split("### One person, day to day", 1)[1].split("```bash", 1)[1].split("```", 1)[0]
    lines = [re.sub(r"\s+#.*$", "", ln).strip() for ln in block.strip().splitlines()]
    cmds = [shlex.split(ln)[1:] for ln in lines if ln.startswith("tracker-lite ")]
    assert [c[0] for c in cmds] == ["calibrate", "train", "finetune", "play", "eval"], cmds
    return cmds


def _run(args, input=None):
    res = CliRunner().invoke(main, args, input=input)
    assert res.exit_code == 0, (args, res.output)
    assert "--preset" not in args
    return res


def _check_runs(runs: Path, where: str) -> None:
    (train,) = list((runs / "p1").glob("train-*"))
    cfg = json.loads((train / "config.json").read_text())
    assert cfg["preset"] == "finger" and cfg["env"]["preset"] == "finger"        # the profile's preset
    summary = json.loads((train / "summary.json").read_text())
    assert summary["eval"]["suite"] == "finger" and summary["eval"]["measured"].startswith(where)


def test_readme_commands_on_the_simulator(dirs):
    cal, runs = dirs
    for cmd in readme_lines():
        i = cmd.index("--port")
        args = cmd[:i] + cmd[i + 2:] + ["--participant", "p1"] + SHORT.get(cmd[0], [])
        if cmd[0] == "calibrate":
            args.append("--yes")
        res = _run(args)
        if cmd[0] in ("play", "eval"):
            assert "measured on the simulator, participant p1" in res.stdout
    _check_runs(runs, "on the simulator")
    res = CliRunner().invoke(main, ["play", "trajectories/slow.csv", "--user", "p1", "--preset", "manip"])
    assert res.exit_code == 2 and "calibrated on a finger" in res.output and "drop --preset" in res.output


def test_readme_commands_over_the_emulator(dirs):
    cal, runs = dirs
    plant = EnvPlant(make_env(make_config("finger", {"env.participant": "p1"}).env, 0), seed=0)
    emu = Emulator(plant, speed=5.0, seed=0, watchdog_ms=1500).start()   # 300 ms of wall time, not 60: the commands'
                                                                          # training shares the cores with the control loop
    try:
        for cmd in readme_lines():
            args = [emu.path if a == "$PORT" else a for a in cmd] + SHORT.get(cmd[0], [])
            res = _run(args, input="300\ny\n" if cmd[0] == "calibrate" else None)   # the limit, then "ramp? y"
            if cmd[0] in ("train", "finetune", "play", "eval"):
                assert f"on the rig at {emu.path}" in res.stdout, res.stdout
                assert "simulator" not in res.stdout
    finally:
        emu.close()
    _check_runs(runs, "on the rig at")
    assert json.loads((cal / "p1.json").read_text())["rig"]["preset"] == "finger"
    (train,) = list((runs / "p1").glob("train-*"))                  # the range gate's interventions are counted
    records = [json.loads(ln) for ln in (train / "metrics.jsonl").read_text().splitlines()]
    assert any("safety/rom_gated" in r for r in records)
    assert "rom_gated" in json.loads((train / "summary.json").read_text())["safety"]


@pytest.mark.parametrize("suite", ["manip"])
def test_a_finger_profile_refuses_the_manip_suite(dirs, suite):
    _run(["calibrate", "--user", "p1", "--participant", "p1", "--yes"])
    res = CliRunner().invoke(main, ["eval", "--suite", suite, "--user", "p1", "--controller", "pid"])
    assert res.exit_code == 2 and "--suite finger" in res.output
