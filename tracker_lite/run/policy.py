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
from ..control.pid import PIDController, PIDGains, PIDLaw, split_forward
from ..files import DamagedFileError, atomic_save_npz, load_npz
from ..envs.spaces import action_to_kpa, kpa_to_action
from ..model import evidence as EV
from ..model.acting import ActingPolicy
from ..model.actor_critic import residual_effort
from ..model.agent import Agent
from ..task.tau import tau_windows

SNAPSHOT = "snapshot.npz"


def save_snapshot(agent: Agent, path: Path, version: int, env_steps: int) -> Path:
    """Write the agent's acting parameters, the config and a version number, atomically."""
    arrays = dict(agent.snapshot())
    arrays["meta/config_json"] = np.frombuffer(json.dumps(to_dict(agent.cfg)).encode(), np.uint8)
    arrays["meta/version"] = np.asarray(version, np.int64)
    arrays["meta/env_steps"] = np.asarray(env_steps, np.int64)
    arrays["meta/updates"] = np.asarray(agent.updates, np.int64)
    if agent.pid is not None:                  # the residual's base: the gains it was learnt on travel with it
        arrays["meta/pid_json"] = _json_bytes(pid_record(agent.pid))
    return atomic_save_npz(path, arrays)


def _json_bytes(d: dict) -> np.ndarray:
    return np.frombuffer(json.dumps(d).encode(), np.uint8)


def pid_record(law: PIDLaw) -> dict:
    """A residual base as JSON: its gains, limits (kPa per muscle) and period."""
    return {"gains": law.gains.to_dict(), "p_limit_kpa": law.p_limit.tolist(), "period_s": law.dt}


def pid_from_record(rec: dict, n_joints: int = 1, n_muscles: int = 2) -> PIDLaw:
    return PIDLaw.make(PIDGains.from_dict(rec["gains"]), n_joints, n_muscles, rec["p_limit_kpa"], rec["period_s"])


def load_snapshot(path: Path) -> tuple[dict[str, np.ndarray], Config, dict]:
    """Read a snapshot: (params, config, meta). Raises DamagedFileError naming the file."""
    data = load_npz(path)
    try:
        cfg = from_dict(json.loads(bytes(data.pop("meta/config_json")).decode()))
    except (KeyError, ValueError) as e:
        raise DamagedFileError(f"{path}: snapshot has no valid config ({e})") from e
    pid = data.pop("meta/pid_json", None)
    meta = {k[5:]: int(data.pop(k)) for k in list(data) if k.startswith("meta/")}
    if pid is not None:
        try:
            meta["pid"] = json.loads(bytes(pid).decode())
            pid_from_record(meta["pid"])
        except (KeyError, TypeError, ValueError) as e:
            raise DamagedFileError(f"{path}: snapshot's residual PID record is not valid ({e})") from e
    if cfg.ac.controller == "tracker+pid" and "pid" not in meta:
        raise DamagedFileError(f"{path}: a tracker+pid snapshot without the PID it is a residual on")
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


class Residual:
    """The residual controller's command: the actor's residual effort added to the PID's, then split.

        r = residual_kpa (x_flexor - x_extensor) / 2,    cmd = split(clip(u_pid(obs, tau) + r))    (model/actor_critic.py)

    The world model's next input is the command sent (scaled like the replay's action), not x. At x = 0
    (an untrained actor's mean) cmd is the PID's command bit for bit: u + 0.0 is u, already in range.
    """

    def __init__(self, law: PIDLaw, residual_kpa: float, p_scale: float, p_limit_kpa=None) -> None:
        lim = law.p_limit if p_limit_kpa is None else np.minimum(law.p_limit, p_limit_kpa)
        self.pid = PIDController(law.gains, law.n, law.m, lim, law.dt)
        self.residual_kpa, self.p_scale = float(residual_kpa), float(p_scale)
        self.last_residual_kpa = np.zeros(law.n)

    def reset(self) -> None:
        self.pid.reset()

    def command(self, carry: dict, x: np.ndarray, obs: np.ndarray, tau_raw: np.ndarray) -> np.ndarray:
        """(m,) kPa for the actor's output x (m,); sets carry["a"] to the command as an action."""
        self.last_residual_kpa = residual_effort(np.asarray(x, np.float64), self.residual_kpa)     # (n,)
        lo, hi = self.pid.effort_limits()
        u = np.clip(self.pid.effort(obs, tau_raw) + self.last_residual_kpa, lo, hi)
        cmd = split_forward(self.pid.law, u[None])[0][0]
        carry["a"] = kpa_to_action(cmd, self.p_scale)[None]
        return cmd


def residual_for(agent, p_limit_kpa=None) -> Residual | None:
    """The Residual of a learned policy (an Agent or an ActingPolicy) trained as tracker+pid, else None."""
    law = getattr(agent, "pid", None)
    if law is None:
        return None
    return Residual(law, agent.cfg.ac.residual_kpa, agent.cfg.env.p_limit_kpa, p_limit_kpa)


class PolicyController:
    """Acts with a learned policy (an Agent or an ActingPolicy), its mean action unless `explore`.

    Keeps the recurrent state between steps; returns pressures in kPa. A policy trained as tracker+pid
    acts as the residual on its PID (`Residual`).
    """

    def __init__(self, agent, p_limit_kpa: float, explore: bool = False) -> None:
        self.agent, self.p_limit, self.explore = agent, p_limit_kpa, explore
        self.residual = residual_for(agent, p_limit_kpa)
        self.reset()

    def reset(self) -> None:
        self.carry = self.agent.init_state(1)
        self.last_gate = None
        if self.residual is not None:
            self.residual.reset()

    def begin_trajectory(self, traj) -> None:
        """Told the episode's whole target (after `reset`): a residual with evidence decides here, once, how much it
        acts on this trajectory (model/evidence.py, trajectory_gate); without being told, it is its PID."""
        ev = getattr(self.agent, "evidence", None)
        if self.residual is None or ev is None:
            return
        cfg = self.agent.cfg
        q = EV.windows(tau_windows(traj, cfg.task.lookahead), cfg, self.agent.ff_envelope, self.agent.n_joints)
        self.last_gate = EV.trajectory_gate(q, ev)
        self.carry["gate"] = np.full(1, self.last_gate, np.float32)

    def act(self, obs: np.ndarray, tau_raw: np.ndarray) -> np.ndarray:
        self.carry, a = self.agent.act(self.carry, obs[None], tau_raw[None], explore=self.explore)
        if self.residual is not None:
            return self.residual.command(self.carry, a[0], obs, tau_raw)
        return action_to_kpa(a[0], self.p_limit)


def policy_from_run(run_dir: Path, cfg: Config | None = None) -> tuple[ActingPolicy, Config]:
    """The acting policy of `run_dir/snapshot.npz`; `cfg` may change env limits, not the model."""
    path = Path(run_dir) / SNAPSHOT
    if not path.is_file():
        raise FileNotFoundError(f"no policy snapshot at {path}: train one first (tracker-lite train)")
    params, snap_cfg, meta = load_snapshot(path)
    acfg = snap_cfg if cfg is None else _with_model_of(cfg, snap_cfg)
    pid = pid_from_record(meta["pid"]) if "pid" in meta else None
    return ActingPolicy.from_params(acfg, params, pid=pid), acfg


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


def build_policy(cfg: Config, run_dir=None, env=None, kind: str | None = None) -> PolicyController:
    """The learned controller of `policy_run_for(cfg, run_dir)`; `.run_dir` says which run.

    kind "tracker" / "tracker+pid" insists on one kind of policy ("policy": whichever the run holds).
    """
    run_dir = policy_run_for(cfg, run_dir)
    agent, acfg = policy_from_run(run_dir, cfg)
    if kind is not None and acfg.ac.controller != kind:
        raise ValueError(f"{run_dir} holds a {acfg.ac.controller} policy, not {kind}: use --controller "
                         f"{acfg.ac.controller} (or policy), or train one with `tracker-lite train --controller {kind}`")
    ctrl = PolicyController(agent, acfg.env.p_limit_kpa)
    if ctrl.residual is not None and env is not None:   # the PID clamps to this env's (the user's) limits too
        ctrl.residual = residual_for(agent, np.minimum(np.asarray(env.p_limit_kpa, np.float64), acfg.env.p_limit_kpa))
    ctrl.run_dir = run_dir
    return ctrl
