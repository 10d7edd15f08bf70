"""The periodic evaluation on a rig (train.rig_eval_every), over the emulator's pty: off by default, and when on it runs
on the rig between training episodes, each printed MSE naming where it was measured."""
from __future__ import annotations

import json

import pytest

from tracker_lite.config import make_config
from tracker_lite.envs import make_env
from tracker_lite.hw.emulator import Emulator, EnvPlant
from tracker_lite.run.runtime import train_threaded

SHORT = {"train.steps": 400, "train.prefill_steps": 200, "train.pretrain_updates": 2, "train.batch": 4,
         "train.seq_len": 16, "env.episode_steps": 100, "train.train_ratio": 0.05, "env.participant": "p1"}


@pytest.mark.parametrize("every", [0, 250])
def test_periodic_evaluation_on_the_rig(tmp_path, every):
    cfg = make_config("finger", {**SHORT, "train.rig_eval_every": every})
    plant = EnvPlant(make_env(cfg.env, 0), seed=0)
    emu = Emulator(plant, speed=5.0, seed=0, watchdog_ms=1500).start()   # 300 ms of wall time, not 60: the learner
                                                                          # shares the cores (a rig-eval test, not a scheduling one)
    lines: list[str] = []
    try:
        summary = train_threaded(cfg, tmp_path / "run", port=emu.path, log=lines.append, eval_limit_steps=20)
    finally:
        emu.close()
    evals = [ln for ln in lines if ln.startswith("eval at ")]
    records = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    periodic = [r for r in records if "eval/mse_mean" in r and not r.get("final")]
    assert summary["eval"]["measured"] == f"on the rig at {emu.path}"             # the final one, on the rig
    assert [r["eval/on_rig"] for r in records if r.get("final")] == [1.0]
    assert not any("simulator" in ln for ln in lines if "MSE" in ln), lines
    if every == 0:                 # the default for a rig: none periodically, and the run says so
        assert not evals and not periodic
        assert any("no periodic evaluation on the rig" in ln and "train.rig_eval_every is 0" in ln for ln in lines)
        return
    # one periodic evaluation, at the episode boundary after 250 steps (300), on the rig, with the snapshot then
    assert len(evals) == 1 and f"measured on the rig at {emu.path}" in evals[0] and evals[0].startswith("eval at 300 ")
    assert "snapshot v" in evals[0]                                 # the policy it measured, not the learner's
    (rec,) = periodic
    assert rec["eval/on_rig"] == 1.0 and rec["step"] == 300 and rec["policy/version"] >= 1
    assert any(ln.startswith("periodic evaluation on the rig") for ln in lines)
    assert rec["eval/mse_mean"] is not None and rec["eval/mse_mean"] >= 0
    assert summary["env_steps"] == 400                           # the evaluation's steps are not training steps
    assert not any("no periodic evaluation" in ln for ln in lines)
