"""The Tracker agent: world model + actor-critic behind the Agent contract.

    init_state(batch) -> carry
    act(carry, obs, tau, explore) -> (carry, action)      action in [-1, 1]^m (model/acting.py)
    train(batch) -> metrics                                one world-model + actor-critic update
    snapshot() -> params                                   what acting needs, as a flat dict of arrays

State is passed explicitly as a carry; the collector and the learner share only the replay and
the snapshot (an `ActingPolicy`). Actions map affinely to pressures (envs/spaces.py).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..config import PID_WARMUP_STEPS, Config
from ..nn import distributions as D
from ..nn.adam import adam_init, adam_update
from ..nn.alloc import keep_freed_memory
from ..nn.io import load_params, save_params
from ..nn.tree import flatten, tree_copy, unflatten
from . import actor_critic as AC
from . import world_model as WM
from .acting import act_step, initial_carry
from .fitting import fitting_input, start_mask
from .tau_bank import TauBank


def pid_states_along(pid, batch: dict) -> tuple[dict, np.ndarray]:
    """The PID's state before each step of a replay batch, as the collector's PID had it; ((B*T, ...) per key, (B*T,)).

    The PID is run along each window on the replayed observations and tau, reset where an episode starts.
    A window misses the integral's history before it (the replay marks every window's first row is_first,
    episode start or not): its states count as warm from PID_WARMUP_STEPS on, or from an episode's start
    later in the window (`warm`, False before).
    """
    obs, tau, first = np.asarray(batch["obs"]), np.asarray(batch["tau"]), np.asarray(batch["is_first"], bool)
    B, T = obs.shape[:2]                                                  # (B, T, obs)
    fresh = pid.init_state(B)
    st = fresh
    out = {k: np.empty((B, T) + v.shape[1:], v.dtype) for k, v in st.items()}
    began = np.zeros(B, bool)
    warm = np.empty((B, T), bool)
    for t in range(T):
        if first[:, t].any():
            st = {k: np.where(first[:, t, None], fresh[k], v) for k, v in st.items()}
        began |= first[:, t] & (t > 0)
        warm[:, t] = began | (t >= PID_WARMUP_STEPS)
        for k, v in st.items():
            out[k][:, t] = v
        _, st, _ = pid.step(st, obs[:, t], tau[:, t])
    return {k: v.reshape((B * T,) + v.shape[2:]) for k, v in out.items()}, warm.reshape(B * T)


def targets_along(is_first: np.ndarray, horizon: int) -> np.ndarray:
    """(B*T,) True where the replay window (B, T) holds the next `horizon` steps of the same episode after a step.

    The residual controller imagines from such a state along the targets that episode tracked from it, not
    along a trajectory drawn at random: from a random target the imagined PID starts far from it and
    saturates (two thirds of its efforts at the limit), a regime that tracking never visits, and a residual
    learnt there made steps and fast sines worse in its own model (docs/results.md, the residual).
    """
    first = np.asarray(is_first, bool)
    B, T = first.shape
    ok = np.zeros((B, T), bool)
    if horizon < T:
        c = np.cumsum(first, axis=1)                                      # (B, T): episode starts at or before t
        ok[:, :T - horizon] = c[:, horizon:] == c[:, :T - horizon]        # none in t+1 .. t+horizon
    return ok.reshape(B * T)


def residual_starts(pid, batch: dict, horizon: int) -> tuple[dict, np.ndarray]:
    """The residual controller's start states in a replay batch: (the PID's state before each step, (B*T,) True
    where that state is warm and the window holds the next `horizon` targets of its episode)."""
    pid_state, warm = pid_states_along(pid, batch)
    ok = warm & targets_along(batch["is_first"], horizon)
    if not ok.any():
        raise ValueError(f"tracker+pid imagines along the replay's own targets: ac.residual_horizon {horizon} leaves no "
                         f"warm start state in a train.seq_len {np.shape(batch['is_first'])[1]} window "
                         f"(config validation checks this)")
    return pid_state, ok


def _check_extra(path, name: str, flat: dict, like_tree: dict) -> None:
    """extra/<name>/... holds a finite copy of `like_tree`, key by key and shape by shape."""
    like = flatten(like_tree)
    if set(flat) != set(like):
        raise ValueError(f"{path}: extra/{name} keys do not match the model's ({sorted(set(flat) ^ set(like))[:3]})")
    for k, v in flat.items():
        if v.shape != like[k].shape:
            raise ValueError(f"{path}: key 'extra/{name}/{k}' has shape {v.shape}, the model has {like[k].shape}")
        if v.dtype.kind != "f" or not np.all(np.isfinite(v)):
            raise ValueError(f"{path}: key 'extra/{name}/{k}' is not a finite float array")


class Agent:
    """Tracker: RSSM world model with tau-conditioned reward, actor and critic on (h, z, tau)."""

    def __init__(self, cfg: Config, train_trajectories=None, n_joints: int = 1, n_muscles: int = 2,
                 seed: int = 0, pid=None) -> None:
        keep_freed_memory()                     # the learner's per-update arrays reuse warm heap pages
        if (cfg.ac.controller == "tracker+pid") != (pid is not None):
            raise ValueError("ac.controller tracker+pid needs the PID it is a residual on (pid=, a control.pid.PIDLaw), "
                             "and only it takes one")
        self.cfg, self.n_joints = cfg, n_joints
        self.pid = pid                          # the residual controller's base: PIDLaw (init_state, step, step_backward)
        self.d = WM.Dims.from_config(cfg, n_joints, n_muscles)
        self.rng = np.random.default_rng(seed)
        init_rng = np.random.default_rng([seed, 1])
        self.wm = WM.init_params(init_rng, self.d)
        self.actor = AC.init_actor(init_rng, self.d, cfg)
        self.critic = AC.init_critic(init_rng, self.d, cfg)
        self.slow_critic = tree_copy(self.critic)
        self.actor_avg = tree_copy(self.actor) if cfg.ac.actor_ema > 0 else None   # the deployed policy, if averaged
        self.opt = {"wm": adam_init(self.wm), "actor": adam_init(self.actor), "critic": adam_init(self.critic)}
        self.updates = 0
        self.lr_scale = 1.0                     # multiplies all three learning rates (run.schedules.lr_scale)
        self.tau_bank = TauBank(train_trajectories, cfg) if train_trajectories else None
        self.ff_envelope = None                 # tracker+pid: where its residual acts (model/actor_critic.py, ff_gate)
        self.evidence = None                    # ... and where real episodes saw it win: set after training (run/select.py)
        if pid is not None:
            if self.tau_bank is None:
                raise ValueError("a tracker+pid agent needs its training targets: its residual acts inside their envelope")
            self.ff_envelope = AC.ff_envelope(self.tau_bank.flat, n_joints)

    # ------------------------------------------------------------------ acting
    @property
    def deployed_actor(self) -> dict:
        """The policy that is evaluated and snapshotted: the averaged actor when `ac.actor_ema` > 0."""
        return self.actor if self.actor_avg is None else self.actor_avg

    def init_state(self, batch: int = 1) -> dict:
        return initial_carry(self.d, batch)

    def act(self, carry: dict, obs: np.ndarray, tau: np.ndarray, explore: bool = False):
        """One control step (model/acting.py): explore=True samples the actor, False the deployed policy's mean."""
        actor = self.actor if explore else self.deployed_actor
        return act_step(self.wm, actor, self.d, self.cfg, self.n_joints, self.rng, carry, obs, tau, explore,
                        self.ff_envelope, None if explore else self.evidence)

    # ------------------------------------------------------------------ learning
    def train(self, batch: dict) -> dict:
        """One update from a replay batch (raw units, (B, T, ...)): world model, then actor, then critic."""
        t0 = time.perf_counter()
        metrics, (hs, zs, tau, fitting) = self.train_world_model(batch)
        allowed = start_mask(self.cfg, batch.get("this_fitting"), hs.shape[0])
        pid_state = None
        if self.pid is not None:
            pid_state, starts = residual_starts(self.pid, batch, self.cfg.ac.imagined_steps)
            allowed = starts if allowed is None else allowed & starts
        metrics.update(self._train_actor_critic(hs, zs, tau, allowed, fitting, pid_state))
        self.updates += 1
        if self.updates % self.cfg.ac.slow_critic_every == 1 or self.cfg.ac.slow_critic_every == 1:
            self.slow_critic = tree_copy(self.critic)
        metrics["train/update_s"] = time.perf_counter() - t0
        return metrics

    def train_world_model(self, batch: dict):
        """One world-model step; returns (metrics, flattened posterior states (h, z), their tau and fitting input)."""
        cfg, d = self.cfg, self.d
        data = WM.prepare_batch(batch, cfg, self.n_joints)
        B, T = data["obs"].shape[:2]
        data["fitting"] = fitting_input(d, batch.get("this_fitting"), B)          # (B, 1) or None
        uniform = self.rng.random((B, T, d.groups)).astype(np.float32)
        _, metrics, cache = WM.loss_forward(self.wm, d, cfg, data, uniform)
        grads = WM.loss_backward(self.wm, d, cfg, cache)
        m = cfg.model
        metrics["wm/grad_norm"] = adam_update(self.wm, grads, self.opt["wm"], m.lr * self.lr_scale, m.eps, m.clip,
                                               m.weight_decay)["grad_norm"]
        hs, zs = cache[-2], cache[-1]                                     # posterior states (B, T, ...)
        fitting = None if data["fitting"] is None else np.repeat(data["fitting"], T, axis=0)   # (B*T, 1), B-major
        return metrics, (hs.reshape(B * T, -1), zs.reshape(B * T, -1), data["tau"].reshape(B * T, -1), fitting)

    def _train_actor_critic(self, h: np.ndarray, z: np.ndarray, tau_batch: np.ndarray,
                            allowed: np.ndarray | None = None, fitting: np.ndarray | None = None,
                            pid_state: dict | None = None) -> dict:
        cfg, d = self.cfg, self.d
        rows = np.arange(h.shape[0]) if allowed is None else np.flatnonzero(allowed)   # this fitting's (and warm) states
        N = rows.size
        n = cfg.ac.start_states if 0 < cfg.ac.start_states < N else N
        idx = rows[self.rng.choice(N, size=n, replace=False)] if n < N else rows
        H = cfg.ac.imagined_steps
        if d.tau == 0:                                                    # ablation: the target is in the state
            taus = np.zeros((n, H + 1, 0), np.float32)
        elif self.pid is not None:                                        # the targets the replay tracked from s_0 on
            taus = tau_batch[idx[:, None] + np.arange(H + 1)]             # (n, H+1, tau): targets_along keeps them in
        elif self.tau_bank is not None:
            taus = self.tau_bank.sample(self.rng, n, H + 1)
        else:                                                             # no training set: hold the batch's tau
            taus = np.repeat(tau_batch[idx][:, None], H + 1, axis=1)
        noise = D.actor_noise(self.rng, (n, H, d.act)).astype(np.float32)
        uniform = self.rng.random((n, H, d.groups)).astype(np.float32)
        base = None
        if self.pid is not None:
            base = AC.PIDBase(self.pid, {k: v[idx] for k, v in pid_state.items()}, cfg.ac.residual_kpa,
                              cfg.env.p_limit_kpa, self.ff_envelope)
        img, cache = AC.imagine_forward(self.wm, d, self.actor, self.slow_critic, cfg, h[idx], z[idx], taus, noise,
                                        uniform, None if fitting is None else fitting[idx], base)
        a_loss = AC.actor_loss(img, cfg)
        a_grads = AC.actor_backward(self.wm, d, self.actor, self.slow_critic, cfg, img, cache)
        ac = cfg.ac
        a_norm = adam_update(self.actor, a_grads, self.opt["actor"], ac.actor_lr * self.lr_scale, ac.eps, ac.clip)["grad_norm"]
        if self.actor_avg is not None:
            self._average_actor(ac.actor_ema)
        c_loss, c_grads = AC.critic_loss_and_grads(self.critic, img)
        c_norm = adam_update(self.critic, c_grads, self.opt["critic"], ac.critic_lr * self.lr_scale, ac.eps, ac.clip)["grad_norm"]
        out = {"actor/loss": a_loss, "actor/grad_norm": a_norm, "actor/entropy": float(img.entropy.mean()),
               "critic/loss": c_loss, "critic/grad_norm": c_norm, "img/reward": float(img.rewards.mean()),
               "img/return": float(img.returns.mean()), "img/value": float(img.values.mean())}
        if img.residuals is not None:
            out["img/residual_kpa"] = float(np.abs(img.residuals).mean())
        return out

    def _average_actor(self, rate: float) -> None:
        """avg <- avg + rate * (actor - avg), in place, leaf by leaf."""
        avg, cur = flatten(self.actor_avg), flatten(self.actor)
        for k, v in avg.items():
            v += np.float32(rate) * (cur[k] - v)

    # ------------------------------------------------------------------ snapshots and checkpoints
    def snapshot(self) -> dict[str, np.ndarray]:
        """Flat dict of what acting needs (world model and the deployed policy), copied."""
        flat = {f"wm/{k}": v.copy() for k, v in flatten(self.wm).items()}
        deployed = self.actor if self.actor_avg is None else self.actor_avg
        flat.update({f"actor/{k}": v.copy() for k, v in flatten(deployed).items()})
        if self.ff_envelope is not None:
            flat["ff/envelope"] = self.ff_envelope.copy()
        if self.evidence is not None:
            flat.update(self.evidence.flat())
        return flat

    def load(self, params: dict[str, np.ndarray]) -> None:
        """Swap in a snapshot's world model and actor (shapes must match)."""
        tree = unflatten(params)
        for name in ("wm", "actor"):
            mine, theirs = flatten(getattr(self, name)), flatten(tree[name])
            if mine.keys() != theirs.keys():
                raise ValueError(f"snapshot {name}: keys differ from this agent's ({sorted(mine.keys() ^ theirs.keys())[:5]})")
            for k, v in theirs.items():
                if v.shape != mine[k].shape:
                    raise ValueError(f"snapshot {name}/{k}: shape {v.shape}, agent has {mine[k].shape}")
            setattr(self, name, unflatten({k: np.array(v, np.float32) for k, v in theirs.items()}))
        if self.actor_avg is not None:           # a snapshot carries the deployed policy: act with it either way
            self.actor_avg = tree_copy(self.actor)

    def state_tree(self) -> dict:
        """The trained parameters, one subtree per optimiser."""
        return {"wm": self.wm, "actor": self.actor, "critic": self.critic}

    def save(self, path: Path) -> Path:
        """Full checkpoint: all parameters, the three optimisers' states and the update count."""
        opt = {"m": {k: s["m"] for k, s in self.opt.items()}, "v": {k: s["v"] for k, s in self.opt.items()},
               "t": self.opt["wm"]["t"]}
        extra = {f"t_{k}": np.asarray(s["t"], np.int64) for k, s in self.opt.items()}
        extra["updates"] = np.asarray(self.updates, np.int64)
        extra.update({f"slow_critic/{k}": v for k, v in flatten(self.slow_critic).items()})
        if self.actor_avg is not None:
            extra.update({f"actor_avg/{k}": v for k, v in flatten(self.actor_avg).items()})
        save_params(path, self.state_tree(), opt_state=opt, extra=extra)
        return Path(path)

    def restore(self, path: Path) -> None:
        """Load a checkpoint written by `save` (keys and shapes must match this agent's config)."""
        params, opt, extra = load_params(path, like=self.state_tree())
        if opt is None:
            raise ValueError(f"{path}: checkpoint holds no optimiser state")
        slow = {k[len("slow_critic/"):]: v for k, v in extra.items() if k.startswith("slow_critic/")}
        avg = {k[len("actor_avg/"):]: v for k, v in extra.items() if k.startswith("actor_avg/")}
        # every extra/ key is checked before anything is replaced, so a refused file leaves this agent whole
        _check_extra(path, "slow_critic", slow, params["critic"])
        if avg:
            _check_extra(path, "actor_avg", avg, params["actor"])
        for k in ("t_wm", "t_actor", "t_critic", "updates"):
            v = extra.get(k)
            if v is None or np.shape(v) != () or v.dtype.kind not in "iu" or int(v) < 0:
                raise ValueError(f"{path}: key 'extra/{k}' missing or not a non-negative integer")
        self.wm, self.actor, self.critic = (params[k] for k in ("wm", "actor", "critic"))
        self.slow_critic = unflatten({k: np.array(v, np.float32) for k, v in slow.items()})
        if self.cfg.ac.actor_ema <= 0:
            self.actor_avg = None
        elif avg:
            self.actor_avg = unflatten({k: np.array(v, np.float32) for k, v in avg.items()})
        else:                                    # a checkpoint from a run without averaging: start at its actor
            self.actor_avg = tree_copy(self.actor)
        self.opt = {k: {"m": opt["m"][k], "v": opt["v"][k], "t": int(extra[f"t_{k}"])} for k in ("wm", "actor", "critic")}
        self.updates = int(extra["updates"])
        self.rng = np.random.default_rng([self.updates, 7])
