"""Where a trained residual acts (run/select.py): selection episodes on the plant, evidence in the snapshot, and a
deployed controller that is never worse than its PID over them."""
import json

import numpy as np

from tracker_lite.config import make_config
from tracker_lite.control import build_pid
from tracker_lite.control.pid import PIDLaw
from tracker_lite.envs.tracking import TrackingEnv
from tracker_lite.files import load_npz
from tracker_lite.hw.factory import make_env_for
from tracker_lite.model import evidence as EV
from tracker_lite.model.agent import Agent
from tracker_lite.nn.tree import flatten
from tracker_lite.run.driver import run_episode, training_trajectories
from tracker_lite.run.evaluate import SELECTION, evaluate_suite
from tracker_lite.run.policy import SNAPSHOT, PolicyController, policy_from_run, save_snapshot
from tracker_lite.run.select import SELECTION_FILE, select_run
from tracker_lite.run.train_loop import train
from tracker_lite.task import generate as g
from tracker_lite.task.typed import TYPES, selection_trajectories, typed_trajectories

CFG = make_config("tiny", {"ac.controller": "tracker+pid"})


def _run_with_a_residual(tmp_path, scale: float):
    tmp_path.mkdir(parents=True, exist_ok=True)
    law = PIDLaw.make(build_pid(CFG).gains, 1, 2, CFG.env.p_limit_kpa, CFG.env.control_period_s)
    agent = Agent(CFG, training_trajectories(CFG, 0), seed=0, pid=law)
    rng = np.random.default_rng(1)
    for v in flatten(agent.actor).values():                 # an actor far from zero: a large, untrained residual
        v += rng.normal(scale=scale, size=v.shape).astype(v.dtype)
    save_snapshot(agent, tmp_path / SNAPSHOT, 1, 0)
    return tmp_path


def _selection_mean(run_dir, evidence):
    pol, cfg = policy_from_run(run_dir)
    pol.evidence = evidence
    return evaluate_suite(cfg, lambda c, run_dir=None, env=None: PolicyController(pol, cfg.env.p_limit_kpa),
                          SELECTION, seed=cfg.train.seed + 500)["mean"]


def test_selection_writes_its_evidence_and_the_deployed_controller_is_no_worse_than_the_pid(tmp_path):
    run = _run_with_a_residual(tmp_path, 2.0)
    sel = select_run(run, log=lambda m: None)
    rec = json.loads((run / SELECTION_FILE).read_text())
    assert rec["decision"] == sel.record["decision"] in ("gated", "pid")
    assert rec["residual"]["mean"] != rec["pid"]["mean"]              # the residual did act on the selection set
    assert set(rec["pid"]["types"]) == set(TYPES) - {"holds"}
    keys = load_npz(run / SNAPSHOT)
    assert keys["ff/evidence_advantage"].shape == (sel.evidence.advantage.size,)
    deployed, _ = policy_from_run(run)
    assert np.array_equal(deployed.evidence.windows, sel.evidence.windows)
    pid_mean = _selection_mean(run, EV.Evidence(np.zeros((0, 6)), np.zeros(0)))
    assert _selection_mean(run, deployed.evidence) <= pid_mean + 1e-12
    if rec["decision"] == "gated":                                   # every moving step of the set, none still
        moving = sum(int(np.count_nonzero(np.diff(t.angle_deg[:, 0]) != 0)) for ts in
                     selection_trajectories(0, 60).values() for t in ts)
        assert 0.5 * moving < sel.evidence.advantage.size < sum(t.n_steps - 1 for ts in
                                                                selection_trajectories(0, 60).values() for t in ts)


def test_a_gated_residual_that_loses_over_the_set_leaves_exactly_the_pid(tmp_path, monkeypatch):
    real_gate = EV.trajectory_gate
    monkeypatch.setattr(EV, "trajectory_gate", lambda q, ev: real_gate(q, ev) if ev is None or
                        ev.advantage.size == 0 else 1.0)               # whatever the evidence: the residual everywhere
    run = _run_with_a_residual(tmp_path, 6.0)
    sel = select_run(run, log=lambda m: None)
    monkeypatch.setattr(EV, "trajectory_gate", real_gate)
    assert sel.record["residual"]["mean"] > sel.record["pid"]["mean"]     # it loses over the set, so
    assert sel.record["decision"] == "pid" and sel.evidence.advantage.size == 0
    deployed, cfg = policy_from_run(run)
    assert deployed.evidence is not None and deployed.evidence.advantage.size == 0
    traj = g.sine(60, 10.0, 15.0, 1.5, name="sine")
    logs = [run_episode(TrackingEnv(make_env_for(cfg, seed=3), cfg.task), ctrl, traj, seed=3)
            for ctrl in (build_pid(cfg), PolicyController(deployed, cfg.env.p_limit_kpa))]
    assert np.array_equal(logs[0].command_kpa, logs[1].command_kpa, equal_nan=True)


def test_the_selection_set_is_not_the_typed_set():
    sel = {t.name: t for ts in selection_trajectories(0.0, 60.0).values() for t in ts}
    typed = [t for ts in typed_trajectories(0.0, 60.0).values() for t in ts]
    assert len(sel) == 7 and all(t.n_steps == 150 for t in sel.values())
    for t in typed:
        for s in sel.values():
            n = min(t.n_steps, s.n_steps)
            assert not np.allclose(t.angle_deg[:n], s.angle_deg[:n])


def test_train_selects_at_its_end_and_records_it(tmp_path):
    cfg = make_config("tiny", {"ac.controller": "tracker+pid", "train.steps": 300})
    summary = train(cfg, tmp_path / "r", log=lambda m: None, eval_limit_steps=20)
    assert summary["selection"]["decision"] in ("gated", "pid")
    assert summary["selection"]["steps"] == 3 * 7 * 19                # three passes, 7 trajectories cut to 20 rows
    assert "ff/evidence_advantage" in load_npz(tmp_path / "r" / SNAPSHOT)
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["selection"] == summary["selection"]


def test_a_safe_state_in_a_pass_ends_the_selection_with_the_pid(tmp_path, monkeypatch):
    import tracker_lite.run.select as S
    real, calls = S.evaluate_suite, []

    def suite(cfg, make, name, **kw):
        calls.append(make.label)
        res = real(cfg, make, name, **kw)
        return dict(res, stopped_by="range") if make.label == "residual" else res
    monkeypatch.setattr(S, "evaluate_suite", suite)
    run = _run_with_a_residual(tmp_path, 2.0)
    sel = select_run(run, log=lambda m: None)
    assert calls == ["pid", "residual"]                             # no pass re-arms a rig a safe state stopped
    assert sel.record["decision"] == "pid" and sel.record["stopped_by"] == "range"
    assert policy_from_run(run)[0].evidence.advantage.size == 0


def test_play_says_how_much_of_the_residual_acted_on_its_trajectory(tmp_path, monkeypatch):
    from click.testing import CliRunner
    from tracker_lite.cli import main
    monkeypatch.setenv("TRACKER_LITE_RUNS", str(tmp_path / "runs"))
    run = _run_with_a_residual(tmp_path / "r", 2.0)
    sel = select_run(run, log=lambda m: None)
    out = tmp_path / "play"
    res = CliRunner().invoke(main, ["play", "trajectories/slow.csv", "--preset", "tiny", "--from-run", str(run),
                                    "--run-dir", str(out)])
    assert res.exit_code == 0, res.output
    gate = json.loads((out / "summary.json").read_text())["residual_gate"]
    assert 0.0 <= gate <= 1.0 and f"residual on this trajectory: {gate:.2f}" in res.output
    if sel.record["decision"] == "pid":
        assert gate == 0.0


def test_the_deployed_policy_is_scored_with_its_selection(tmp_path, monkeypatch):
    """finetune's "deployed" figure (users/finetune.py, evaluate_deployed) scores what play would run: before the
    selection the residual acts everywhere; after a selection that kept the PID it is the PID's score exactly."""
    from tracker_lite.users.finetune import _evaluate, evaluate_deployed
    run = _run_with_a_residual(tmp_path, 6.0)
    pid = _evaluate(CFG, lambda: build_pid(CFG), None, 40, None, 1)
    ungated = evaluate_deployed(CFG, run, limit_steps=40)
    assert [r["mse"] for r in ungated["trajectories"]] != [r["mse"] for r in pid["trajectories"]]
    real_gate = EV.trajectory_gate
    monkeypatch.setattr(EV, "trajectory_gate", lambda q, ev: real_gate(q, ev) if ev is None or
                        ev.advantage.size == 0 else 1.0)
    assert select_run(run, log=lambda m: None).record["decision"] == "pid"
    monkeypatch.setattr(EV, "trajectory_gate", real_gate)
    deployed = evaluate_deployed(CFG, run, limit_steps=40)
    assert [r["mse"] for r in deployed["trajectories"]] == [r["mse"] for r in pid["trajectories"]]
