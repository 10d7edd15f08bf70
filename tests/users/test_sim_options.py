"""--participant / --reattach reach the simulator in every command that builds one."""
import json
from pathlib import Path

from click.testing import CliRunner

from tracker_lite.cli import main

SLOW = str(Path(__file__).resolve().parents[2] / "trajectories" / "slow.csv")


def test_eval_and_play_take_participant_and_reattach(tmp_path):
    res = CliRunner().invoke(main, ["eval", "--suite", "finger", "--controller", "pid", "--participant", "p3",
                                    "--reattach", "2", "--limit-steps", "15", "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["participant"] == "p3"
    base = CliRunner().invoke(main, ["eval", "--suite", "finger", "--controller", "pid", "--participant", "p3",
                                     "--limit-steps", "15", "--json"])
    assert json.loads(base.stdout)["mean"] != json.loads(res.stdout)["mean"]     # the re-fitting changed the finger
    out = tmp_path / "play"
    res = CliRunner().invoke(main, ["play", SLOW, "--preset", "finger", "--controller", "pid",
                                    "--participant", "p2", "--reattach", "5", "--run-dir", str(out)])
    assert res.exit_code == 0, res.output
    env = json.loads((out / "config.json").read_text())["env"]
    assert (env["participant"], env["reattach_seed"]) == ("p2", 5)
    res = CliRunner().invoke(main, ["eval", "--suite", "finger", "--participant", "p9"])
    assert res.exit_code != 0 and "unknown participant 'p9'" in res.output
    for cmd in (["train"], ["tune-pid"], ["calibrate"], ["finetune"], ["emulate"]):
        res = CliRunner().invoke(main, cmd + ["--help"])
        assert "--participant" in res.output and "--reattach" in res.output, cmd
