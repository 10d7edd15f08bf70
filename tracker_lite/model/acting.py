"""Acting with a learned policy: the world model's filter plus the deployed actor, nothing else.

`act_step` is the one control step both the training `Agent` and an `ActingPolicy` take. An
`ActingPolicy` holds what acting needs (world model, deployed actor, its own noise stream): no
critic and no optimiser state. It is what the learner hands the collector and what a snapshot
file loads into.
"""
from __future__ import annotations

import numpy as np

from ..config import Config
from ..nn import distributions as D
from ..nn.tree import flatten, tree_copy, unflatten
from . import actor_critic as AC
from . import evidence as EV
from . import world_model as WM


def act_step(wm: dict, actor: dict, d: WM.Dims, cfg: Config, n_joints: int, rng: np.random.Generator,
             carry: dict, obs: np.ndarray, tau: np.ndarray, explore: bool, envelope: np.ndarray | None = None,
             evidence: EV.Evidence | None = None):
    """Raw obs (B, obs) and raw tau (B, tau) -> (carry, action (B, act) in [-1, 1]).

    envelope: the residual controller's (tau,) envelope (model/actor_critic.py, ff_gate), None for the paper's actor.
    evidence: where real episodes saw the residual beat its PID (model/evidence.py); with it the residual is scaled by
      carry["gate"] (B,), the trajectory's gate, 0 if absent; None: wherever the envelope lets it.

    explore=True samples the action from the actor; False takes the mean of its truncated normal.
    DreamerV2 evaluates with the mode clip(tanh(m)), but a wide distribution pressed against a bound
    puts its mode on the bound while its samples act well inside: on the simulator the mode scored
    about 3x worse MSE than the mean. The latent is sampled from the posterior in both cases
    (DreamerV2's eval_state_mean=False).
    """
    o, t = WM.model_inputs(np.atleast_2d(obs), np.atleast_2d(tau), cfg, n_joints)
    B = o.shape[0]
    uniform = rng.random((B, d.groups)).astype(np.float32)                 # (B, G) latents sampled
    h, z = WM.obs_step(wm, d, carry["h"], carry["z"], carry["a"], o, carry["first"], uniform)
    gate = None
    if evidence is not None:             # the trajectory's gate (evidence.trajectory_gate); never told it: the PID
        gate = np.asarray(carry.get("gate", np.zeros(B)), np.float32)
    raw = AC.actor_forward(actor, cfg, n_joints, np.concatenate([z, h], axis=-1), t, envelope, gate)[0]  # (B, 2 act)
    if explore:
        a = D.actor_dist_forward(raw, D.actor_noise(rng, (B, d.act)).astype(np.float32))[0]
    else:
        a = D.actor_mean(raw)
    a = np.asarray(a, np.float32)
    out = {"h": h, "z": z, "a": a, "first": np.zeros(B, bool)}
    if "gate" in carry:
        out["gate"] = carry["gate"]
    return out, a


def initial_carry(d: WM.Dims, batch: int = 1) -> dict:
    h, z = WM.initial_state(batch, d)
    return {"h": h, "z": z, "a": np.zeros((batch, d.act), np.float32), "first": np.ones(batch, bool)}


class ActingPolicy:
    """World model + deployed actor behind the Agent contract's acting half: init_state and act."""

    def __init__(self, cfg: Config, wm: dict, actor: dict, n_joints: int, n_muscles: int,
                 rng: np.random.Generator, pid=None, ff_envelope: np.ndarray | None = None,
                 evidence: EV.Evidence | None = None) -> None:
        self.cfg, self.n_joints = cfg, n_joints
        self.d = WM.Dims.from_config(cfg, n_joints, n_muscles)
        self.wm, self.actor, self.rng = wm, actor, rng
        self.pid = pid              # tracker+pid: the PID the actor's output is a residual on (run/policy.py adds it)
        self.ff_envelope = ff_envelope    # tracker+pid: where the residual acts (the training targets' envelope)
        self.evidence = evidence          # tracker+pid: ... and where real episodes saw it win (model/evidence.py)

    @classmethod
    def from_agent(cls, agent, seed) -> "ActingPolicy":
        """A copy of a training agent's world model and deployed actor, with its own noise stream."""
        return cls(agent.cfg, tree_copy(agent.wm), tree_copy(agent.deployed_actor), agent.n_joints, agent.d.act,
                   np.random.default_rng(seed), agent.pid, agent.ff_envelope, agent.evidence)

    @classmethod
    def from_params(cls, cfg: Config, params: dict[str, np.ndarray], n_joints: int = 1, n_muscles: int = 2,
                    seed=0, pid=None) -> "ActingPolicy":
        """From a snapshot's flat `wm/...` and `actor/...` arrays; keys and shapes must match `cfg`'s model."""
        d = WM.Dims.from_config(cfg, n_joints, n_muscles)
        shapes_rng = np.random.default_rng(0)
        like = {"wm": WM.init_params(shapes_rng, d), "actor": AC.init_actor(shapes_rng, d, cfg)}
        tree = unflatten(params)
        out = {}
        for name in ("wm", "actor"):
            mine, theirs = flatten(like[name]), flatten(tree.get(name, {}))
            if mine.keys() != theirs.keys():
                raise ValueError(f"snapshot {name}: keys differ from this model's ({sorted(mine.keys() ^ theirs.keys())[:5]})")
            for k, v in theirs.items():
                if v.shape != mine[k].shape:
                    raise ValueError(f"snapshot {name}/{k}: shape {v.shape}, the model has {mine[k].shape}")
            out[name] = unflatten({k: np.array(v, np.float32) for k, v in theirs.items()})
        if (cfg.ac.controller == "tracker+pid") != (pid is not None):
            raise ValueError("a tracker+pid policy acts on its PID (pid=), and only it takes one")
        envelope = evidence = None
        if pid is not None:
            envelope = np.asarray(tree.get("ff", {}).get("envelope", np.zeros(0)), np.float32)
            if envelope.shape != (d.tau,) or not np.all(np.isfinite(envelope) & (envelope > 0)):
                raise ValueError(f"snapshot ff/envelope: a tracker+pid snapshot carries its residual's envelope, "
                                 f"{d.tau} positive numbers; got shape {envelope.shape}")
            evidence = EV.from_tree(tree.get("ff", {}), d.tau)
        return cls(cfg, out["wm"], out["actor"], n_joints, n_muscles, np.random.default_rng(seed), pid, envelope,
                   evidence)

    def init_state(self, batch: int = 1) -> dict:
        return initial_carry(self.d, batch)

    def act(self, carry: dict, obs: np.ndarray, tau: np.ndarray, explore: bool = False):
        return act_step(self.wm, self.actor, self.d, self.cfg, self.n_joints, self.rng, carry, obs, tau, explore,
                        self.ff_envelope, None if explore else self.evidence)
