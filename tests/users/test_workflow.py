"""train --user, play --user and finetune --user end to end on the simulator with the tiny presets (mechanics, seconds)."""
import hashlib
import json
import re
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from tracker_lite.cli import main
from tracker_lite.files import load_npz

SLOW = str(Path(__file__).resolve().parents[2] / "trajectories" / "slow.csv")
# these tests read runs, not their learning curves: only the final evaluation (the periodic ones cost more
# than the training itself at the tiny preset)
NO_PERIODIC_EVAL = ("--set", "train.eval_every=0")


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """alice (p1, 250 kPa) and bob (p2) calibrated and trained once with finger+tiny."""
    root = tmp_path_factory.mktemp("users")
    env = {"TRACKER_LITE_CALIBRATION_DIR": str(root / "calibration"), "TRACKER_LITE_RUNS": str(root / "runs"),
           "OPENBLAS_NUM_THREADS": "1"}
    run = lambda args: CliRunner().invoke(main, args, env=env)     # noqa: E731
    for user, who, kpa in (("alice", "p1", "250"), ("bob", "p2", "300")):
        res = run(["calibrate", "--user", user, "--participant", who, "--yes", "--max-kpa", kpa])
        assert res.exit_code == 0, res.output
        res = run(["train", "--user", user, "--preset", "finger+tiny", *NO_PERIODIC_EVAL])
        assert res.exit_code == 0, res.output
    return root, run


def _calibrate_and_train(world, user: str, participant: str, *train_args: str) -> Path:
    """Calibrate `user` as the simulated `participant` and train once; returns the run folder."""
    root, run = world
    res = run(["calibrate", "--user", user, "--participant", participant, "--yes"])
    assert res.exit_code == 0, res.output
    res = run(["train", "--user", user, *train_args, *NO_PERIODIC_EVAL])
    assert res.exit_code == 0, res.output
    (base,) = list((root / "runs" / user).glob("train-*"))
    return base


def _state(root: Path) -> dict:
    return {str(p.relative_to(root)): (p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
            for p in root.rglob("*") if p.is_file()}


def test_train_user_uses_the_profile(world):
    root, _ = world
    prof = json.loads((root / "calibration" / "alice.json").read_text())
    (run,) = list((root / "runs" / "alice").glob("train-*"))
    cfg = json.loads((run / "config.json").read_text())
    lo, hi = prof["reachable_range_deg"]
    assert cfg["env"]["user"] == "alice" and cfg["env"]["p_limit_kpa"] == 250.0
    assert cfg["env"]["zero_offset_deg"] == prof["zero_offset_deg"] and cfg["env"]["participant"] == "p1"
    assert cfg["task"]["angle_min_deg"] == max(0.0, lo + 2.0) and cfg["task"]["angle_max_deg"] == min(40.0, hi - 2.0)
    eps = [load_npz(p) for p in sorted((run / "episodes").glob("*.npz"))]
    targets = np.concatenate([e["target"][:, 0] for e in eps])
    pressures = np.concatenate([e["obs"][:, 2:4] for e in eps])
    assert targets.min() >= cfg["task"]["angle_min_deg"] - 1e-6 and targets.max() <= cfg["task"]["angle_max_deg"] + 1e-6
    assert pressures.max() <= 250.0 + 5.0          # the user's limit (plus pressure-sensor noise)
    assert (run / "snapshot.npz").is_file() and list((root / "runs" / "bob").glob("train-*"))


def test_play_user_uses_their_policy_and_limits(world):
    root, run = world
    res = run(["play", SLOW, "--preset", "finger", "--user", "alice"])
    assert res.exit_code == 0, res.output
    assert "policy from" in res.output and "runs/alice/train-" in res.output and "MSE" in res.stdout
    (out,) = list((root / "runs" / "alice").glob("play-*"))
    assert json.loads((out / "config.json").read_text())["env"]["p_limit_kpa"] == 250.0
    rows = [r for r in (out / "episode.csv").read_text().splitlines() if not r.startswith("#")]   # "# frame: ..."
    head = rows[0].split(",")
    cols = [head.index("u1_kpa"), head.index("u2_kpa")]
    u = np.array([[float(r.split(",")[c] or "nan") for c in cols] for r in rows[1:]])    # (T, 2), last row empty
    assert np.nanmax(u) <= 250.0 + 1e-9 and np.nanmax(u) > 0
    res = run(["play", SLOW, "--preset", "finger", "--user", "carol"])
    assert res.exit_code == 1 and "calibrate --user carol" in res.output


def test_finetune_resumes_and_changes_only_that_users_files(world):
    root, run = world
    before = _state(root)
    (base,) = list((root / "runs" / "alice").glob("train-*"))
    res = run(["finetune", "--user", "alice", "--preset", "finetune+tiny", "--reattach", "3", "--limit-steps", "60",
               "--set", "ac.actor_ema=0.05", "--set", "train.train_ratio=0.2"])
    assert res.exit_code == 0, res.output
    assert "resumed at 600 env steps" in res.output and "zero offset re-measured" in res.output
    m = re.search(r"MSE before fine-tuning ([\d.]+) \+/- [\d.]+ deg\^2, after ([\d.]+) \+/-", res.stdout)
    assert m, res.stdout
    (new,) = list((root / "runs" / "alice").glob("finetune-*"))
    rec = json.loads((new / "finetune.json").read_text())
    assert rec["base_run"] == str(base) and rec["base_env_steps"] == 600 and rec["finetune_env_steps"] == 600
    assert f"{rec['before']['mean']:.2f}" == m.group(1) and f"{rec['after']['mean']:.2f}" == m.group(2)
    ckpt = base / "checkpoints" / "ckpt-00000600.npz"
    assert (new / ("checkpoints" if rec["kept"] == "after" else "finetuned-checkpoints") / "ckpt-00001200.npz").is_file()
    assert len(list((new / "episodes").glob("*.npz"))) > len(list((base / "episodes").glob("*.npz")))
    cfg = json.loads((new / "config.json").read_text())
    assert cfg["env"]["reattach_seed"] == 3 and cfg["env"]["user"] == "alice" and cfg["train"]["steps"] == 1200
    assert cfg["train"]["lr_decay_steps"] == 600                  # a learning-rate decay would span the fine-tune only
    assert cfg["finetune"]["this_fitting_share"] == 0.5            # the finetune preset's knob reaches the run
    assert cfg["ac"]["actor_ema"] == 0.05 and rec["knobs"]["ac.actor_ema"] == 0.05     # and so does --set
    # the fine-tune's own ratio (tiny: 0.1 in the base run) counts from the resume: 0.2 x 600 more updates
    base_updates = json.loads((base / "summary.json").read_text())["updates"]
    assert json.loads((new / "summary.json").read_text())["updates"] == base_updates + 120
    assert "after fine-tuning: MSE" in res.output and "(the averaged actor, ac.actor_ema 0.05)" in res.output
    listed = set(json.loads((new / "episodes" / "base-chunks.json").read_text())["chunks"])
    assert listed == {p.name for p in (base / "episodes").glob("*.npz")}  # base chunks marked, the new ones not
    after = _state(root)
    changed = {k for k in after if before.get(k) != after[k]}
    gone = set(before) - set(after)
    assert not gone
    allowed = lambda k: k == "calibration/alice.json" or k.startswith(f"runs/alice/{new.name}/")   # noqa: E731
    assert changed and all(allowed(k) for k in changed), sorted(k for k in changed if not allowed(k))
    prof = json.loads((root / "calibration" / "alice.json").read_text())
    assert prof["zero_offset_deg"] == cfg["env"]["zero_offset_deg"] == rec["zero_offset_deg"]
    assert prof["history"][-1]["run"] == new.name
    assert before[str(ckpt.relative_to(root))] == after[str(ckpt.relative_to(root))]
    res = run(["play", SLOW, "--preset", "finger", "--user", "alice", "--reattach", "3"])
    assert res.exit_code == 0 and f"runs/alice/{new.name}" in res.output, res.output
    # the re-measured offset belongs to re-fitting 3: that is the simulated fitting from now on
    assert prof["rig"]["reattach_seed"] == 3 and prof["history"][-1]["reattach_seed"] == 3
    res = run(["play", SLOW, "--preset", "finger", "--user", "alice", "--controller", "pid"])
    assert res.exit_code == 0, res.output
    play_cfg = json.loads((sorted((root / "runs" / "alice").glob("play-*"))[-1] / "config.json").read_text())
    assert play_cfg["env"]["reattach_seed"] == 3
    kept = _state(root)
    for cmd in (["play", SLOW, "--preset", "finger", "--user", "alice", "--reattach", "5"],
                ["train", "--user", "alice", "--preset", "finger+tiny", "--reattach", "-1"]):
        res = run(cmd)
        assert res.exit_code == 1 and "measured in re-fitting 3" in res.output, res.output
        assert _state(root) == kept                                 # refused before anything was written
    # on the simulator each figure is the mean of 3 passes over the suite, and the passes are kept
    assert rec["eval_repeats"] == 3
    for key in ("before", "after"):
        assert len(rec[key]["repeat_means"]) == 3
        for t in rec[key]["trajectories"]:
            assert len(t["mse_repeats"]) == 3 and abs(t["mse"] - np.mean(t["mse_repeats"])) < 1e-9
        assert abs(rec[key]["mean"] - np.mean([t["mse"] for t in rec[key]["trajectories"]])) < 1e-9


def test_repeated_evaluation_is_deterministic_and_its_first_pass_is_the_single_one(world, monkeypatch):
    from tracker_lite.config import load_config
    from tracker_lite.users.finetune import evaluate_checkpoint, latest_checkpoint
    root, _ = world
    monkeypatch.setenv("TRACKER_LITE_CALIBRATION_DIR", str(root / "calibration"))
    (base,) = list((root / "runs" / "bob").glob("train-*"))
    cfg, ckpt = load_config(base / "config.json"), latest_checkpoint(base)
    one = evaluate_checkpoint(cfg, ckpt, limit_steps=40)
    two = evaluate_checkpoint(cfg, ckpt, limit_steps=40, repeats=2)
    assert two["repeat_means"][0] == one["mean"] and "repeat_means" not in one
    assert two["repeat_means"][1] != one["mean"]                       # the second pass draws other noise
    assert evaluate_checkpoint(cfg, ckpt, limit_steps=40, repeats=2)["mean"] == two["mean"]
    with pytest.raises(ValueError, match="repeats"):
        evaluate_checkpoint(cfg, ckpt, repeats=0)


def test_eval_user_uses_their_policy_range_and_limit(world):
    root, run = world
    res = run(["eval", "--suite", "finger", "--user", "bob", "--limit-steps", "30", "--json"])
    assert res.exit_code == 0, res.output
    assert "user bob: limit 300 kPa" in res.output and "policy from" in res.output and "runs/bob/" in res.output
    rec = json.loads(res.stdout[res.stdout.index("{"):])
    assert rec["participant"] == "p2" and len(rec["trajectories"]) == 4
    res = run(["eval", "--suite", "finger", "--user", "bob", "--controller", "pid", "--limit-steps", "30"])
    assert res.exit_code == 0 and "policy from" not in res.output, res.output
    res = run(["eval", "--suite", "finger", "--user", "../etc"])
    assert res.exit_code == 2 and "user" in res.output.lower()


def test_finetune_refusals(world):
    root, run = world
    before = _state(root)
    res = run(["finetune", "--user", "alice", "--set", "model.deter=8"])
    assert res.exit_code == 2 and "only finetune.this_fitting_share" in res.output and "model.deter" in res.output
    assert _state(root) == before                                   # refused before anything was written
    from tracker_lite.users.finetune import FINETUNE_KNOBS
    helptext = " ".join(run(["finetune", "--help"]).output.split())
    assert all(k in helptext for k in FINETUNE_KNOBS)               # --help names every knob --set accepts
    res = run(["finetune", "--user", "carol"])
    assert res.exit_code == 1 and "calibrate --user carol" in res.output
    res = run(["calibrate", "--user", "dave", "--participant", "p3", "--yes"])
    assert res.exit_code == 0, res.output
    res = run(["finetune", "--user", "dave"])
    assert res.exit_code == 1 and "train --user dave" in res.output
    (bob_run,) = list((root / "runs" / "bob").glob("train-*"))
    res = run(["finetune", "--user", "alice", "--base", str(bob_run), "--preset", "finetune+tiny"])
    assert res.exit_code == 1 and "pressure limit" in res.output      # bob's run has a 300 kPa action scale
    res = run(["finetune", "--user", "alice", "--steps", "5", "--minutes", "1"])
    assert res.exit_code == 2
    res = run(["train", "--user", "alice", "--preset", "manip"])     # alice was calibrated on the finger
    assert res.exit_code == 2 and "--preset manip is a manip preset" in res.output


def test_finetune_with_the_debug_preset_resumes_and_changes_only_that_users_files(world):
    """The issue's test as written: the debug preset (full-size model, a short run that learns)."""
    root, run = world
    base = _calibrate_and_train(world, "carol", "p3", "--preset", "finger+debug", "--steps", "1000")
    before = _state(root)
    res = run(["finetune", "--user", "carol", "--preset", "finetune+debug", "--steps", "200", "--reattach", "3",
               "--limit-steps", "40", "--eval-repeats", "1"])
    assert res.exit_code == 0, res.output
    assert "resumed at 1000 env steps" in res.output and "zero offset re-measured" in res.output
    (new,) = list((root / "runs" / "carol").glob("finetune-*"))
    rec = json.loads((new / "finetune.json").read_text())
    assert rec["base_env_steps"] == 1000 and rec["finetune_env_steps"] == 200 and rec["eval_repeats"] == 1
    assert (new / "checkpoints" / "ckpt-00001200.npz").is_file()
    cfg = json.loads((new / "config.json").read_text())
    assert cfg["model"]["deter"] == json.loads((base / "config.json").read_text())["model"]["deter"] == 64
    after = _state(root)
    assert not set(before) - set(after)
    changed = {k for k in after if before.get(k) != after[k]}
    allowed = lambda k: k == "calibration/carol.json" or k.startswith(f"runs/carol/{new.name}/")   # noqa: E731
    assert changed and all(allowed(k) for k in changed), sorted(k for k in changed if not allowed(k))


def test_eval_world_model_of_a_user_run_prints_the_reward_check(world):
    root, run = world
    (train,) = list((root / "runs" / "alice").glob("train-*"))
    res = run(["eval", "--world-model", str(train)])
    assert res.exit_code == 0, res.output
    assert "world model (prior only)" in res.stdout and "tracking offset, angle - target [deg]:" in res.stdout
    assert re.search(r"reward head's optimum angle error \[deg\]: [+-]\d+\.\d\d", res.stdout), res.stdout
    assert (train / "world_model_open_loop.svg").is_file()


@pytest.mark.parametrize("gain", [False, True])
def test_finetune_with_the_fitting_input(world, gain):
    """--set finetune.fitting_input=true (given here by its earlier name model.fitting_input, which still works;
    and fitting_gain: also c * a): the base checkpoint is widened
    in the new run only, before scores as the base's policy, and the fine-tune trains c's weights; the base
    run's files are untouched."""
    root, run = world
    user = "gwen" if gain else "erin"                                # one user per case: the world is shared
    base = _calibrate_and_train(world, user, "p3", "--preset", "finger+tiny")
    before = _state(root)
    res = run(["finetune", "--user", user, "--preset", "finetune+tiny", "--reattach", "3", "--limit-steps", "60",
               "--eval-repeats", "1", "--set", "model.fitting_input=true", "--set", f"model.fitting_gain={str(gain).lower()}"])
    assert res.exit_code == 0, res.output
    (new,) = list((root / "runs" / user).glob("finetune-*"))
    rec = json.loads((new / "finetune.json").read_text())
    assert rec["knobs"]["finetune.fitting_input"] is True and rec["knobs"]["finetune.fitting_gain"] is gain
    assert json.loads((new / "config.json").read_text())["finetune"]["fitting_input"] is True
    w_base = load_npz(base / "checkpoints" / "ckpt-00000600.npz")["params/wm/img_in/w"]
    w_seed = load_npz(new / "checkpoints" / "ckpt-00000600.npz")["params/wm/img_in/w"]
    w_end = load_npz(new / "checkpoints" / "ckpt-00001200.npz")["params/wm/img_in/w"]
    extra = 1 + 2 * gain                                             # c's row (and c * a's, one per muscle)
    assert w_seed.shape[0] == w_base.shape[0] + extra and not w_seed[-extra:].any()
    np.testing.assert_array_equal(w_seed[:-extra], w_base)
    assert np.abs(w_end[-extra:]).max(axis=1).min() > 0             # its rows learnt from both fittings' rows
    res = run(["eval", "--suite", "finger", "--user", user, "--limit-steps", "40"])
    assert res.exit_code == 0, res.output                           # the fine-tuned run plays with its c
    changed = {k for k, v in _state(root).items() if before.get(k) != v}
    assert not any(k.startswith(f"runs/{user}/{base.name}/") for k in changed)


def _worse_after(evaluate):
    """finetune's evaluation, 100 deg^2 worse for its "after" folder: a fine-tune that loses."""
    def worse(cfg, what, out=None, *args, **kw):
        res = evaluate(cfg, what, out, *args, **kw)
        return dict(res, mean=res["mean"] + 100.0) if out is not None and out.name == "after" else res
    return worse


def test_finetune_keeps_the_better_of_before_and_after(world, monkeypatch):
    """A fine-tune that scores worse than the policy it started from leaves that policy as the user's latest."""
    import tracker_lite.users.finetune as F
    from tracker_lite.run.policy import load_snapshot
    root, run = world
    monkeypatch.setattr(F, "evaluate_checkpoint", _worse_after(F.evaluate_checkpoint))
    _calibrate_and_train(world, "hana", "p1", "--preset", "finger+tiny")
    res = run(["finetune", "--user", "hana", "--preset", "finetune+tiny", "--limit-steps", "40",
               "--set", "train.train_ratio=0.2"])
    assert res.exit_code == 0, res.output
    assert "kept the policy from before fine-tuning" in res.output, res.output
    (new,) = list((root / "runs" / "hana").glob("finetune-*"))
    rec = json.loads((new / "finetune.json").read_text())
    assert rec["kept"] == "before" and rec["after"]["mean"] > rec["before"]["mean"]
    assert (new / "snapshot-finetuned.npz").is_file() and (new / "finetuned-checkpoints" / "ckpt-00001200.npz").is_file()
    assert [p.name for p in (new / "checkpoints").glob("ckpt-*.npz")] == ["ckpt-00000600.npz"]
    _, _, meta = load_snapshot(new / "snapshot.npz")
    assert meta["env_steps"] == 600                                  # the policy before fine-tuning
    _, _, meta = load_snapshot(new / "snapshot-finetuned.npz")
    assert meta["env_steps"] == 1200


def test_a_users_residual_learns_on_the_users_tuned_pid(world):
    """train --user --controller tracker+pid copies runs/NAME/pid_gains.json into the run: its base and its PID column."""
    root, run = world
    res = run(["calibrate", "--user", "ivan", "--participant", "p2", "--yes"])
    assert res.exit_code == 0, res.output
    shipped = json.loads((Path(__file__).resolve().parents[2] / "tracker_lite" / "control" / "pid_gains_finger.json").read_text())
    mine = dict(shipped, gains=dict(shipped["gains"], kp=7.75))
    (root / "runs" / "ivan").mkdir(parents=True, exist_ok=True)
    (root / "runs" / "ivan" / "pid_gains.json").write_text(json.dumps(mine))
    res = run(["train", "--user", "ivan", "--preset", "finger+tiny", "--controller", "tracker+pid", *NO_PERIODIC_EVAL])
    assert res.exit_code == 0, res.output
    (new,) = list((root / "runs" / "ivan").glob("train-*"))
    assert json.loads((new / "pid_gains.json").read_text())["gains"]["kp"] == 7.75
    from tracker_lite.run.policy import load_snapshot
    assert load_snapshot(new / "snapshot.npz")[2]["pid"]["gains"]["kp"] == 7.75
    # the glove re-fitted and the PID re-tuned for it: the fine-tune learns on the re-tuned PID, and says so
    (root / "runs" / "ivan" / "pid_gains.json").write_text(json.dumps(dict(mine, gains=dict(mine["gains"], kp=6.5))))
    res = run(["finetune", "--user", "ivan", "--preset", "finetune+tiny", "--reattach", "3", "--limit-steps", "60"])
    assert res.exit_code == 0, res.output
    assert "re-tuned since the base run" in res.output, res.output
    (ft,) = list((root / "runs" / "ivan").glob("finetune-*"))
    assert json.loads((ft / "pid_gains.json").read_text())["gains"]["kp"] == 6.5
    rec = json.loads((ft / "finetune.json").read_text())
    assert rec["residual_pid"] == str(root / "runs" / "ivan" / "pid_gains.json")
    assert rec["scored"] == "deployed" and rec["selection"]["decision"] in ("gated", "pid")    # what play runs, scored
    assert f"after fine-tuning: MSE {rec['after']['mean']:.2f}" in res.output and "(as deployed: the residual" in res.output
    assert load_snapshot(ft / "snapshot.npz")[2]["pid"]["gains"]["kp"] == 6.5
    # not re-tuned since: the base run's PID goes on, and the message says how to re-tune it
    res = run(["finetune", "--user", "ivan", "--preset", "finetune+tiny", "--reattach", "3", "--limit-steps", "60",
               "--base", str(ft)])
    assert res.exit_code == 0, res.output
    assert f"(the base run's; after a re-fitting, `tracker-lite tune-pid --user ivan` re-tunes it)" in res.output


def test_a_residual_fine_tune_that_loses_as_deployed_leaves_the_base_policy_and_its_selection(world, monkeypatch):
    """tracker+pid: before and after are the deployed policies (each snapshot with its selection); when the fine-tuned
    one loses, the run's snapshot is the base's, byte for byte with its evidence, and so is its selection."""
    import tracker_lite.users.finetune as F
    from tracker_lite.files import load_npz
    root, run = world
    monkeypatch.setattr(F, "evaluate_deployed", _worse_after(F.evaluate_deployed))
    _calibrate_and_train(world, "ines", "p1", "--preset", "finger+tiny", "--controller", "tracker+pid")
    (base,) = list((root / "runs" / "ines").glob("train-*"))
    res = run(["finetune", "--user", "ines", "--preset", "finetune+tiny", "--limit-steps", "40",
               "--set", "train.train_ratio=0.2"])
    assert res.exit_code == 0, res.output
    (new,) = list((root / "runs" / "ines").glob("finetune-*"))
    rec = json.loads((new / "finetune.json").read_text())
    assert rec["kept"] == "before" and rec["scored"] == "deployed"
    a, b = load_npz(new / "snapshot.npz"), load_npz(base / "snapshot.npz")
    assert sorted(a) == sorted(b) and all(np.array_equal(a[k], b[k]) for k in a)
    assert "ff/evidence_advantage" in a
    sel = json.loads((new / "selection.json").read_text())
    assert sel["selected_in"] == str(base) and sel["decision"] == json.loads((base / "selection.json").read_text())["decision"]
    assert (new / "selection-finetuned.json").is_file() and (new / "snapshot-finetuned.npz").is_file()
