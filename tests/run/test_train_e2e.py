"""End-to-end: `train --preset debug`, then `eval` with the trained policy (part of CI)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from tracker_lite.cli import main
from tracker_lite.config import make_config
from tracker_lite.model.agent import Agent
from tracker_lite.run.policy import policy_from_run
from tracker_lite.run.evaluate import evaluate_policy
from tracker_lite.run.train_loop import train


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


def test_sync_resume_continues_where_the_replay_is_without_repeating_metrics(tmp_path):
    """Killed after its checkpoint at step 200 but with 350 steps in the replay, the synchronous trainer
    resumes at 350 (the replay counts), not 200: no step is collected twice, no metrics step logged twice."""
    run = tmp_path / "run"
    cfg = make_config("tiny", {"train.steps": 400, "train.checkpoint_every": 200, "train.eval_every": 0})
    lines = []

    def stop_at_350(msg):
        lines.append(msg)
        if msg.startswith("step 350/"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, run, log=stop_at_350)
    for p in (run / "checkpoints").glob("ckpt-00000350.*"):     # as if killed before the final checkpoint
        p.unlink()
    summary = train(cfg, run, resume=True, log=lines.append)
    rec = summary["recovered"]
    assert rec["checkpoint_env_steps"] == 200 and rec["replay_env_steps"] == 350
    assert any("resumed at 350 env steps" in m for m in lines) and summary["env_steps"] == 400
    records = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    progress = [r["step"] for r in records if "fps" in r]
    assert progress == sorted(set(progress)) and 350 in progress and 400 in progress
