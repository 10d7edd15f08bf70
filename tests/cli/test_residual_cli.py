"""CLI: train --controller tracker+pid, then play and eval --by-type with it (tiny preset: mechanics, seconds)."""
import json

import pytest
from click.testing import CliRunner

from tracker_lite.cli import main
from tracker_lite.cli.tune_cmd import format_with_baseline
from tracker_lite.task.typed import TYPES


@pytest.fixture(scope="module")
def residual_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("residual")
    run = root / "res"
    res = CliRunner().invoke(main, ["train", "--preset", "tiny", "--controller", "tracker+pid", "--run-dir", str(run),
                                    "--set", "train.eval_every=0"], env={"OPENBLAS_NUM_THREADS": "1"})
    assert res.exit_code == 0, res.output
    return run, res.output


def test_train_records_the_controller_and_its_pid(residual_run):
    run, out = residual_run
    assert json.loads((run / "config.json").read_text())["ac"]["controller"] == "tracker+pid"
    assert json.loads((run / "pid_gains.json").read_text())["copied_from"].endswith("pid_gains_manip.json")
    assert "the residual's base is the PID of" in out


def test_eval_by_type_prints_each_type_beside_the_tuned_pid(residual_run):
    run, _ = residual_run
    res = CliRunner().invoke(main, ["eval", "--suite", "manip", "--by-type", "--controller", "tracker+pid",
                                    "--from-run", str(run), "--json"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["suite"] == "typed" and list(out["types"]) == list(TYPES) == list(out["baseline"]["types"])
    assert out["policy_run"] == str(run)
    holds = [t for t in out["trajectories"] if t["type"] == "holds"]
    assert len(holds) == 2 and all(t["mse"] < 5.0 for t in holds)
    text = format_with_baseline(out)                 # what the command prints without --json
    assert "| type: fast sines |" in text and "per type: steps " in text


def test_play_refuses_the_wrong_kind_of_policy(residual_run, tmp_path):
    run, _ = residual_run
    res = CliRunner().invoke(main, ["play", "trajectories/slow.csv", "--preset", "finger", "--controller", "tracker",
                                    "--from-run", str(run), "--run-dir", str(tmp_path / "p")])
    assert res.exit_code != 0 and "holds a tracker+pid policy, not tracker" in res.output, res.output
    res = CliRunner().invoke(main, ["play", "trajectories/manip/08_sine_slow.csv", "--controller", "tracker+pid",
                                    "--from-run", str(run), "--run-dir", str(tmp_path / "q")])
    assert res.exit_code == 0 and "MSE" in res.stdout, res.output
