"""End-to-end: `train --preset debug`, then `eval` with the trained policy (part of CI)."""
from __future__ import annotations

import json

import numpy as np
from click.testing import CliRunner

from tracker_lite.cli import main
from tracker_lite.config import make_config
from tracker_lite.model.agent import Agent
from tracker_lite.run.policy import policy_from_run
from tracker_lite.run.evaluate import evaluate_policy


def test_train_debug_then_eval_beats_untrained(tmp_path, monkeypatch):
    monkeypatch.setenv("TRACKER_LITE_RUNS", str(tmp_path))
    run = tmp_path / "debug-run"
    res = CliRunner().invoke(main, ["train", "--preset", "debug", "--seed", "0", "--run-dir", str(run)])
    assert res.exit_code == 0, res.output
    for name in ("config.json", "metrics.jsonl", "snapshot.npz", "summary.json"):
        assert (run / name).is_file(), name
    assert list((run / "episodes").glob("*.npz")) and list((run / "checkpoints").glob("ckpt-*.npz"))
    summary = json.loads((run / "summary.json").read_text())
    assert summary["env_steps"] == make_config("debug").train.steps and summary["updates"] > 0

    trained, cfg = policy_from_run(run)
    untrained = Agent(cfg, seed=0)
    r_trained = np.mean([t["total_reward"] for t in evaluate_policy(cfg, trained, None, seed=0)["trajectories"]])
    r_untrained = np.mean([t["total_reward"] for t in evaluate_policy(cfg, untrained, None, seed=0)["trajectories"]])
    assert r_trained > r_untrained + 0.25 * abs(r_untrained), (r_trained, r_untrained)

    res = CliRunner().invoke(main, ["eval", "--suite", "manip", "--controller", "policy"])
    assert res.exit_code == 0, res.output
    assert "mean +/- std" in res.output


def test_resume_continues_from_checkpoint(tmp_path):
    run = tmp_path / "r"
    r = CliRunner()
    res = r.invoke(main, ["train", "--preset", "tiny", "--steps", "300", "--run-dir", str(run)])
    assert res.exit_code == 0, res.output
    n_files = len(list((run / "episodes").glob("*.npz")))
    res = r.invoke(main, ["train", "--resume", "--run-dir", str(run), "--steps", "450"])
    assert res.exit_code == 0, res.output
    assert "resumed at 300 env steps" in res.output
    assert len(list((run / "episodes").glob("*.npz"))) > n_files
    assert json.loads((run / "summary.json").read_text())["env_steps"] == 450


def test_same_seed_same_run_other_seed_another(tmp_path):
    """Learning results are reproducible from a seed and a command (on one machine and BLAS build)."""
    def train(name: str, seed: int) -> dict:
        run = tmp_path / name
        res = CliRunner().invoke(main, ["train", "--preset", "tiny", "--steps", "300", "--seed", str(seed),
                                        "--run-dir", str(run)])
        assert res.exit_code == 0, res.output
        assert json.loads((run / "summary.json").read_text())["updates"] > 0     # it learned, not only initialised
        with np.load(run / "snapshot.npz", allow_pickle=False) as z:
            return {k: z[k] for k in z.files}

    a, b, c = train("a", 5), train("b", 5), train("c", 6)
    assert a.keys() == b.keys() == c.keys() and a
    assert all(np.array_equal(a[k], b[k]) for k in a)               # bit for bit
    assert not all(np.array_equal(a[k], c[k]) for k in a)
