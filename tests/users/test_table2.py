"""benchmarks/table2.py runs its whole chain (and its --pid-only rows) at smoke size and prints the table with its command."""
import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

import benchmark_scripts
from tracker_lite.config import load_config
from tracker_lite.control.tune import fitting_of

ROOT = Path(__file__).resolve().parents[2]


def _table2():
    return benchmark_scripts.load("table2")


def test_table2_smoke(tmp_path, monkeypatch):
    out = tmp_path / "t2"
    cmd = [sys.executable, str(ROOT / "benchmarks" / "table2.py"), "--out", str(out), "--participants", "p2",
           "--preset", "finger+tiny", "--finetune-preset", "finetune+tiny", "--train-steps", "300",
           "--finetune-steps", "100", "--limit-steps", "40", "--pid-budget-s", "3"]
    # --pid-only first, in the same folder: no training, the PID's three cells in the configs the stages will use
    pid = subprocess.run(cmd + ["--pid-only"], capture_output=True, text=True, timeout=300, cwd=tmp_path,
                         env={"PATH": "/usr/bin:/bin", "OPENBLAS_NUM_THREADS": "1"})
    assert pid.returncode == 0, pid.stderr[-2000:]
    assert "start train" not in pid.stderr and not (out / "runs" / "table2-p2" / "train-300").exists()
    (prow,) = json.loads((out / "table2-pid.json").read_text())["rows"]
    cells = prow["tuned_pid"]
    assert prow["reattach_seed"] == 3 and all(cells[k]["mean"] > 0 for k in ("first", "untouched", "retuned"))
    # the untouched cell runs the first fitting's gains in the re-fitting; the re-tuned one the re-fitting's own
    assert cells["untouched"]["gains_file"] == cells["first"]["gains_file"] == cells["gains"]["first"]
    assert cells["retuned"]["gains_file"] == cells["gains"]["refit"] != cells["gains"]["first"]
    assert [json.loads(Path(cells["gains"][k]).read_text())["fitting"]["reattach_seed"] for k in ("first", "refit")] == [-1, 3]
    assert re.search(r"\| p2 \| 3 \| [+-][\d.]+ / [+-][\d.]+ \| [\d.]+ \| [\d.]+ \| [\d.]+ \| [\d.]+ \+/- [\d.]+ \|",
                     pid.stdout), pid.stdout
    assert "command: OPENBLAS_NUM_THREADS=1 python benchmarks/table2.py" in pid.stdout
    assert (out / "table2-pid.md").read_text() == pid.stdout
    profile = (out / "calibration" / "table2-p2.json").read_text()
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path,
                         env={"PATH": "/usr/bin:/bin", "OPENBLAS_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr[-2000:]
    # ... and the pipeline ran in the very fittings --pid-only built: it reuses both tunings, and scores the same
    assert "tuning the PID" not in res.stderr and "calibrate done before, reused" in res.stderr
    for stage, key in (("train-300", "first"), ("finetune-r3-100-x3-ema0.003-sr1-fg1-fi1-lrf0-rf0.5-tr0.1", "refit")):
        built = fitting_of(load_config(out / "runs" / "table2-p2" / stage / "config.json"))
        assert json.loads(json.dumps(built)) == prow["fittings"][key]
    (row,) = json.loads((out / "table2.json").read_text())["rows"]
    assert all(row["tuned_pid"][k]["mean"] == cells[k]["mean"] for k in ("first", "untouched", "retuned"))
    assert "finetune re-zero" not in [h.get("event") for h in json.loads(profile).get("history", [])]  # none written
    assert "| p2 (reattach seed 3) |" in res.stdout and "command: OPENBLAS_NUM_THREADS=1 python benchmarks/table2.py" in res.stdout
    assert row["first_env_steps"] == 300 and row["finetune_env_steps"] == 100
    assert set(row["pid"]) == {"first", "refit"} and all(v > 0 for v in row["pid"].values())
    assert "shipped PID: first fitting / re-fitting" in res.stdout and "mean of 3 pass(es)" in res.stdout
    # the PID tuned for p2 in each fitting: scored in the first, and untouched / re-tuned in the re-fitting
    assert set(row["tuned_pid"]) == {"first", "untouched", "retuned", "gains"}
    assert all(row["tuned_pid"][k]["mean"] > 0 for k in ("first", "untouched", "retuned"))
    tuned = [json.loads(Path(row["tuned_pid"]["gains"][k]).read_text())["fitting"] for k in ("first", "refit")]
    assert tuned[0]["reattach_seed"] == -1 and tuned[1]["reattach_seed"] == 3 and tuned[0]["user"] == "table2-p2"
    assert re.search(r"\| p2 \| [\d.]+ \| [\d.]+ \| \*\*[\d.]+ \+/- [\d.]+\*\* \|", res.stdout), res.stdout
    assert f"target met for {int(row['ok'])} of 1" in res.stdout
    assert len(row["first"]["repeat_means"]) == 3 and len(row["finetuned"]["repeat_means"]) == 3
    assert (out / "runs" / "table2-p2" / "finetune-r3-100-x3-ema0.003-sr1-fg1-fi1-lrf0-rf0.5-tr0.1" / "finetune.json").is_file()
    # --reattach auto: seeds 1 and 2 fail the feasibility rule for p2 (the PID loses > 25 %), 3 passes
    pick = json.loads((out / "reattach-auto-lim40.json").read_text())
    assert pick["seed"] == 3 and [t["seed"] for t in pick["tried"]] == [1, 2, 3]
    first = pick["first_fitting_pid"]["p2"]
    assert all(t["pid"]["p2"] > 1.25 * first for t in pick["tried"][:2]) and pick["tried"][2]["pid"]["p2"] <= 1.25 * first
    assert (out / "calibration" / "table2-p2.json").is_file() and (out / "table2.md").read_text().startswith("Table II")
    # a second call reuses every finished stage and prints the same table
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=tmp_path,
                           env={"PATH": "/usr/bin:/bin", "OPENBLAS_NUM_THREADS": "1"})
    assert again.returncode == 0 and "reused" in again.stderr and again.stdout == res.stdout
    assert "fine-tuned / first (the target: <= 1.10)" in res.stdout
    # --score-repeats scores the same checkpoints again with more passes, without retraining
    more = subprocess.run(cmd + ["--score-repeats", "4"], capture_output=True, text=True, timeout=300, cwd=tmp_path,
                          env={"PATH": "/usr/bin:/bin", "OPENBLAS_NUM_THREADS": "1"})
    assert more.returncode == 0, more.stderr[-2000:]
    assert "start" not in more.stderr and "mean of 4 pass(es)" in more.stdout
    (row4,) = json.loads((out / "table2.json").read_text())["rows"]
    assert all(len(row4[k]["repeat_means"]) == 4 for k in ("first", "reattached", "finetuned"))
    # ... scored exactly as the fine-tune stage scores them: with its 3 passes, re-scoring gives its own figures
    t2 = _table2()
    monkeypatch.setenv("TRACKER_LITE_CALIBRATION_DIR", str(out / "calibration"))
    ft_dir = out / "runs" / "table2-p2" / "finetune-r3-100-x3-ema0.003-sr1-fg1-fi1-lrf0-rf0.5-tr0.1"
    rec = json.loads((ft_dir / "finetune.json").read_text())
    (ft_dir / "finetune.json").write_text(json.dumps(dict(rec, eval_repeats=1)))        # pretend it scored once
    a = argparse.Namespace(out=str(out), train_steps=300, finetune_steps=100, eval_repeats=3, score_repeats=None,
                           limit_steps=40, finetune_preset="finetune+tiny", finetune_sets=[])
    again3 = t2.finetune_scores(a, out / "runs" / "table2-p2", 3, json.loads((ft_dir / "finetune.json").read_text()))
    for key in ("before", "after"):
        assert again3[key]["repeat_means"] == rec[key]["repeat_means"]
    # benchmarks/reward_check.py reads the same folder: one row per finished run, its figures printed
    check = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "reward_check.py"), "--out", str(out),
                            "--participants", "p2", "--steps", "300"], capture_output=True, text=True, timeout=300,
                           cwd=tmp_path, env={"PATH": "/usr/bin:/bin", "OPENBLAS_NUM_THREADS": "1"})
    assert check.returncode == 0, check.stderr[-2000:]
    rows = [line for line in check.stdout.splitlines() if line.startswith("| p2 ")]
    assert [r.split()[2] for r in rows] == ["train-300", "finetune-r3-100-x3-ema0.003-sr1-fg1-fi1-lrf0-rf0.5-tr0.1"], check.stdout
    assert all(re.search(r"\| [+-]\d+\.\d\d \| [+-]\d+\.\d\d \| [+-]\d+\.\d\d / \d+\.\d\d \|", r) for r in rows), rows
    assert re.search(r"\| [+-]\d+\.\d\d \|$", rows[1]) and rows[0].endswith("|  |"), rows   # first fitting: fine-tunes only


def test_recovered_share():
    table2 = _table2()
    row = lambda first, before, after: {"first": {"mean": first}, "reattached": {"mean": before},
                                        "finetuned": {"mean": after}}
    assert table2.recovered(row(1.0, 3.0, 1.0)) == 1.0          # back to the first training
    assert table2.recovered(row(1.0, 3.0, 2.0)) == 0.5
    assert table2.recovered(row(1.0, 3.0, 0.5)) == 1.25         # below the first
    assert table2.recovered(row(1.0, 3.0, 3.5)) == -0.25        # worse than before fine-tuning
    assert table2.recovered(row(2.0, 1.5, 1.0)) is None         # the re-fitting lost nothing


def test_ratio_noise():
    table2 = _table2()
    row = {"first": {"mean": 2.0, "repeat_means": [1.9, 2.1]}, "finetuned": {"mean": 2.2, "repeat_means": [2.2, 2.2]}}
    ratio, se = table2.ratio_noise(row)
    # first: sd 0.1414, se 0.1, relative 0.05; fine-tuned: no spread -> ratio's se 1.1 * 0.05
    assert abs(ratio - 1.1) < 1e-12 and abs(se - 0.055) < 1e-9
    assert table2.ratio_noise({"first": {"mean": 2.0}, "finetuned": {"mean": 1.0}}) == (0.5, None)


def test_a_stopped_stage_is_taken_up_again(tmp_path):
    """A killed first training resumes from its checkpoint; a killed fine-tune's folder is cleared and re-run."""
    t2 = _table2()
    a = argparse.Namespace(out=str(tmp_path), train_steps=300, finetune_steps=100, eval_repeats=3, score_repeats=None,
                           limit_steps=None, finetune_preset="finetune+tiny", finetune_sets=[], sets=[], seed=0,
                           preset="finger+tiny", max_kpa=None)
    runs = tmp_path / "runs" / "table2-p2"
    base = runs / "train-300"
    (base / "checkpoints").mkdir(parents=True)
    (base / "config.json").write_text("{}")
    stages = dict((name, cmd) for name, _, cmd in t2.stage_commands("p2", a, 3))
    assert "--resume" not in stages["train"]                     # no checkpoint yet: a fresh start
    (base / "checkpoints" / "ckpt-00000200.json").write_text("{}")
    stages = dict((name, cmd) for name, _, cmd in t2.stage_commands("p2", a, 3))
    assert stages["train"][-3:] == ["--run-dir", str(base), "--resume"]
    (base / "summary.json").write_text("{}")                     # finished: its marker is there, nothing to resume
    assert "--resume" not in dict((n, c) for n, _, c in t2.stage_commands("p2", a, 3))["train"]
    new = t2.finetune_dir(a, runs, 3)
    (new / "episodes").mkdir(parents=True)
    (new / "episodes" / "x.npz").write_bytes(b"")
    assert t2.clear_interrupted_finetune(new) and not new.exists()
    new.mkdir(parents=True)
    (new / "finetune.json").write_text("{}")                     # a finished one is never touched
    assert not t2.clear_interrupted_finetune(new) and (new / "finetune.json").is_file()


def test_a_first_training_on_a_re_zeroed_profile_is_refused(tmp_path):
    """A profile copied after fine-tunes carries a re-fitting's zero offset: no first training on it."""
    import pytest
    t2 = _table2()
    cal = tmp_path / "calibration"
    cal.mkdir()
    prof = {"user": "table2-p1", "zero_offset_deg": -4.43,
            "history": [{"event": "calibrate"}, {"event": "finetune re-zero", "zero_offset_deg": -4.43}]}
    (cal / "table2-p1.json").write_text(json.dumps(prof))
    (cal / "table2-p2.json").write_text(json.dumps({**prof, "history": [{"event": "calibrate"}]}))
    t2.check_first_fitting(tmp_path, ["p2"], 300)                 # calibrated only: fine
    with pytest.raises(SystemExit, match="re-zeroed by a fine-tune"):
        t2.check_first_fitting(tmp_path, ["p1", "p2"], 300)
    done = tmp_path / "runs" / "table2-p1" / "train-300"
    done.mkdir(parents=True)
    (done / "summary.json").write_text("{}")                      # its first training is done: fine-tunes may go on
    t2.check_first_fitting(tmp_path, ["p1", "p2"], 300)
    a = argparse.Namespace(out=str(tmp_path), train_steps=300, finetune_steps=100, eval_repeats=3, score_repeats=None,
                           limit_steps=None, finetune_preset="finetune+tiny", finetune_sets=[], sets=[], seed=0,
                           preset="finger+tiny", max_kpa=None)
    train = dict((n, c) for n, _, c in t2.stage_commands("p3", a, 3))["train"]
    assert train[train.index("--reattach") + 1] == "-1"           # the first training names the first fitting


def test_first_only_reports_the_first_training_against_the_tuned_pid(tmp_path):
    """--first-only (item 5's unseen participants): calibrate and train, no re-fitting; Tracker / tuned PID each."""
    out = tmp_path / "t2"
    cmd = [sys.executable, str(ROOT / "benchmarks" / "table2.py"), "--out", str(out), "--participants", "p2",
           "--first-only", "--preset", "finger+tiny", "--train-steps", "300", "--limit-steps", "40",
           "--pid-budget-s", "3", "--eval-repeats", "1"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path,
                         env={"PATH": "/usr/bin:/bin", "OPENBLAS_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr[-2000:]
    assert re.search(r"\| p2 \| [\d.]+ \| [\d.]+ \| \*\*[\d.]+ \+/- [\d.]+\*\* \| (yes|no) \|", res.stdout), res.stdout
    assert "below the tuned PID on" in res.stdout and "finetune" not in res.stderr
    (row,) = json.loads((out / "table2-first.json").read_text())["rows"]
    assert row["first_env_steps"] == 300 and row["tuned_pid"]["mean"] > 0
    gains = json.loads((out / "runs" / "table2-p2" / "pid-first" / "pid_gains.json").read_text())
    assert gains["fitting"]["reattach_seed"] == -1 and gains["fitting"]["user"] == "table2-p2"
    assert not any(out.glob("runs/table2-p2/finetune-*")) and not (out / "table2.md").exists()


def test_the_residual_learns_on_the_pid_each_fitting_was_tuned_for(tmp_path):
    """With ac.controller=tracker+pid the chain puts the user's tuned PID in place before each training, as a user
    runs `tune-pid --user` after each calibration: the first training's base is the first fitting's tuned PID,
    the fine-tune's the re-fitting's, the very PIDs of the table's columns; each kind of target is printed."""
    out = tmp_path / "t2"
    cmd = [sys.executable, str(ROOT / "benchmarks" / "table2.py"), "--out", str(out), "--participants", "p2",
           "--preset", "finger+tiny", "--finetune-preset", "finetune+tiny", "--train-steps", "300",
           "--finetune-steps", "100", "--limit-steps", "40", "--pid-budget-s", "3", "--eval-repeats", "1",
           "--set", "ac.controller=tracker+pid"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, cwd=tmp_path,
                         env={"PATH": "/usr/bin:/bin", "OPENBLAS_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr[-2000:]
    runs = out / "runs" / "table2-p2"
    gains = lambda f: json.loads(f.read_text())["gains"]                              # noqa: E731
    (ft,) = list(runs.glob("finetune-*"))
    assert gains(runs / "train-300" / "pid_gains.json") == gains(runs / "pid-first" / "pid_gains.json")
    assert gains(ft / "pid_gains.json") == gains(runs / "pid-refit-r3" / "pid_gains.json")
    assert gains(runs / "pid-first" / "pid_gains.json") != gains(runs / "pid-refit-r3" / "pid_gains.json")
    rec = json.loads((ft / "finetune.json").read_text())
    assert rec["residual_pid"] == str(runs / "pid_gains.json")
    (row,) = json.loads((out / "table2.json").read_text())["rows"]           # the cells are what play runs
    assert rec["scored"] == "deployed" and row["finetuned"]["mean"] == rec["after"]["mean"]
    assert row["reattached"]["mean"] == rec["before"]["mean"] and row["ungated"]["finetuned"] > 0
    assert "the same runs' checkpoints, the residual everywhere" in res.stdout
    for name in ("slow", "faster", "fast", "step"):
        assert re.search(rf"\| p2 \| {name} \| [\d.]+ \| [\d.]+ \| [\d.]+ \| [\d.]+ \| [\d.]+ \| [\d.]+ \|", res.stdout), res.stdout
