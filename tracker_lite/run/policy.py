"""The learned policy at run time: snapshot files and a Controller over the Agent's `act`.

A snapshot holds what acting needs (world model and actor) plus the config that built them,
written atomically; `PolicyController` turns it into `act(obs, tau_raw) -> pressures (kPa)`.
`build_policy` is the "policy" entry of `tracker_lite.run.controllers`.
"""
from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import numpy as np

from ..config import Config, from_dict, to_dict
from ..files import DamagedFileError, atomic_save_npz, load_npz
from ..envs.spaces import action_to_kpa
from ..model.acting import ActingPolicy
from ..model.agent import Agent

SNAPSHOT = "snapshot.npz"


def save_snapshot(agent: Agent, path: Path, version: int, env_steps: int) -> Path:
    """Write the agent's acting parameters, the config and a version number, atomically."""
    arrays = dict(agent.snapshot())
    arrays["meta/config_json"] = np.frombuffer(json.dumps(to_dict(agent.cfg)).encode(), np.uint8)
    arrays["meta/version"] = np.asarray(version, np.int64)
    arrays["meta/env_steps"] = np.asarray(env_steps, np.int64)
    arrays["meta/updates"] = np.asarray(agent.updates, np.int64)
    return atomic_save_npz(path, arrays)


def load_snapshot(path: Path) -> tuple[dict[str, np.ndarray], Config, dict]:
    """Read a snapshot: (params, config, meta). Raises DamagedFileError naming the file."""
    data = load_npz(path)
    try:
        cfg = from_dict(json.loads(bytes(data.pop("meta/config_json")).decode()))
    except (KeyError, ValueError) as e:
        raise DamagedFileError(f"{path}: snapshot has no valid config ({e})") from e
    meta = {k[5:]: int(data.pop(k)) for k in list(data) if k.startswith("meta/")}
    return data, cfg, meta


def run_owner(run_dir: Path) -> str | None:
    """The user a run belongs to ("" for none): its config.json's env.user, else its snapshot's; None if unreadable."""
    run_dir = Path(run_dir)
    try:
        if (run_dir / "config.json").is_file():
            return str(json.loads((run_dir / "config.json").read_text()).get("env", {}).get("user", ""))
        return load_snapshot(run_dir / SNAPSHOT)[1].env.user
    except (OSError, ValueError, AttributeError, DamagedFileError):
        return None


def latest_run(root: Path, user: str = "") -> Path | None:
    """The most recently written run under `root` (searched recursively) holding a snapshot and belonging to `user`.

    With user "" only runs that belong to no user are candidates: a person's policy is never picked by recency.
    """
    found = sorted(Path(root).glob(f"**/{SNAPSHOT}"), key=lambda p: p.stat().st_mtime)
    mine = [p.parent for p in found if run_owner(p.parent) == user]
    return mine[-1] if mine else None


def policy_run_for(cfg: Config, run_dir=None) -> Path:
    """The run a learned controller loads its snapshot from; every learned controller selects it here.

    An explicit `run_dir` wins. Otherwise the newest run under the runs root ($TRACKER_LITE_RUNS, else runs/)
    that belongs to `cfg.env.user`, and with no user only runs that belong to no user.
    """
    if run_dir is not None:
        return Path(run_dir)
    root = Path(os.environ.get("TRACKER_LITE_RUNS", "runs"))
    user = cfg.env.user
    found = latest_run(root, user)
    if found is None:
        whose = f"of user {user!r}" if user else "that belongs to no user"
        raise FileNotFoundError(f"no trained policy {whose} under {root}/: run `tracker-lite train"
                                f"{' --user ' + user if user else ''}` first, or pass --from-run RUN_DIR "
                                f"{'' if user else 'or --user NAME '}(or use --controller pid)")
    return found


class PolicyController:
    """Acts with a learned policy (an Agent or an ActingPolicy), its mean action unless `explore`.

    Keeps the recurrent state between steps; returns pressures in kPa.
    """

    def __init__(self, agent, p_limit_kpa: float, explore: bool = False) -> None:
        self.agent, self.p_limit, self.explore = agent, p_limit_kpa, explore
        self.reset()

    def reset(self) -> None:
        self.carry = self.agent.init_state(1)

    def act(self, obs: np.ndarray, tau_raw: np.ndarray) -> np.ndarray:
        self.carry, a = self.agent.act(self.carry, obs[None], tau_raw[None], explore=self.explore)
        return action_to_kpa(a[0], self.p_limit)


def policy_from_run(run_dir: Path, cfg: Config | None = None) -> tuple[ActingPolicy, Config]:
    """The acting policy of `run_dir/snapshot.npz`; `cfg` may change env limits, not the model."""
    path = Path(run_dir) / SNAPSHOT
    if not path.is_file():
        raise FileNotFoundError(f"no policy snapshot at {path}: train one first (tracker-lite train)")
    params, snap_cfg, _ = load_snapshot(path)
    acfg = snap_cfg if cfg is None else _with_model_of(cfg, snap_cfg)
    return ActingPolicy.from_params(acfg, params), acfg


def _with_model_of(cfg: Config, snap_cfg: Config) -> Config:
    """`cfg` with everything the trained networks depend on taken from the snapshot's config.

    That is the model sizes (the fitting input among them), the lookahead and the normalisation (angle and velocity scales and
    the pressure limit that maps actions to kPa); the env's own limits still clamp every command.
    """
    task = dataclasses.replace(cfg.task, lookahead=snap_cfg.task.lookahead,
                               angle_scale_deg=snap_cfg.task.angle_scale_deg,
                               velocity_scale_dps=snap_cfg.task.velocity_scale_dps)
    env = dataclasses.replace(cfg.env, p_limit_kpa=snap_cfg.env.p_limit_kpa)
    return dataclasses.replace(cfg, model=snap_cfg.model, ac=snap_cfg.ac, finetune=snap_cfg.finetune, task=task, env=env)


def build_policy(cfg: Config, run_dir=None, env=None) -> PolicyController:
    """The "policy" controller: the snapshot of `policy_run_for(cfg, run_dir)`; `.run_dir` says which run."""
    run_dir = policy_run_for(cfg, run_dir)
    agent, acfg = policy_from_run(run_dir, cfg)
    ctrl = PolicyController(agent, acfg.env.p_limit_kpa)
    ctrl.run_dir = run_dir
    return ctrl
