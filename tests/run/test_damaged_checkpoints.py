"""A checkpoint damaged in any one key (wrong shape, NaN or negative, missing) is skipped by name; the older one loads."""
from __future__ import annotations

import numpy as np
import pytest

from tracker_lite.config import make_config
from tracker_lite.model.agent import Agent
from tracker_lite.nn.tree import flatten
from tracker_lite.run.checkpoints import Checkpoints, Progress

CFG = make_config("tiny", {"ac.actor_ema": 0.01})       # with an averaged actor: every kind of extra/ key


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    """A run folder with two checkpoints (100 and 200 env steps); the newer one's arrays."""
    run = tmp_path_factory.mktemp("run")
    agent = Agent(CFG, seed=0)
    ck = Checkpoints(run, keep=3)
    ck.save(agent, Progress(env_steps=100, episodes=1))
    agent.updates = 7
    newest = ck.save(agent, Progress(env_steps=200, episodes=2))
    with np.load(newest, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    return run, newest, arrays


def _damaged(v: np.ndarray, how: str) -> np.ndarray | None:
    if how == "shape":
        return np.zeros(v.shape + (2,), v.dtype)
    if how == "value":                                   # NaN in a float array, -1 in a counter
        return np.full(v.shape, np.nan if v.dtype.kind == "f" else -1, v.dtype)
    return None                                          # missing


@pytest.mark.parametrize("how", ["shape", "value", "missing"])
def test_any_damaged_key_falls_back_to_the_older_checkpoint(saved, how):
    run, newest, arrays = saved
    # every extra/, meta/ and counter key, and two of each params/ and optimiser-moment group
    groups: dict[str, list[str]] = {}
    for k in arrays:
        groups.setdefault("/".join(k.split("/")[:2]) if k.startswith(("params/", "opt/m/", "opt/v/")) else k, []).append(k)
    keys = [k for g in groups.values() for k in g[:2] if not (how == "value" and arrays[k].dtype.kind not in "fiu")]
    assert any(k.startswith("extra/slow_critic/") for k in keys) and any(k.startswith("extra/actor_avg/") for k in keys)
    agent = Agent(CFG, seed=1)
    try:
        for key in keys:
            bad = dict(arrays)
            v = _damaged(arrays[key], how)
            if v is None:
                del bad[key]
            else:
                bad[key] = v
            with open(newest, "wb") as f:
                np.savez(f, **bad)
            agent.updates, said = -1, []
            progress = Checkpoints(run, keep=3).restore_latest(agent, said.append)
            assert progress is not None and progress.env_steps == 100, f"{how} {key}: did not fall back"
            assert len(said) == 1 and "skipping damaged checkpoint ckpt-00000200.npz" in said[0], (key, said)
            assert agent.updates == 0                          # the older checkpoint's state, whole
            for name, mine in (("slow_critic", agent.slow_critic), ("actor_avg", agent.actor_avg)):
                like = flatten(agent.critic if name == "slow_critic" else agent.actor)
                assert {k: a.shape for k, a in flatten(mine).items()} == {k: a.shape for k, a in like.items()}
    finally:
        with open(newest, "wb") as f:
            np.savez(f, **arrays)


def test_the_undamaged_newest_checkpoint_loads(saved):
    run, _, _ = saved
    agent, said = Agent(CFG, seed=1), []
    progress = Checkpoints(run, keep=3).restore_latest(agent, said.append)
    assert progress.env_steps == 200 and agent.updates == 7 and said == []
