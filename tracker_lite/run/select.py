"""Where a trained residual acts: the selection episodes, their evidence, and the check that it keeps the user no worse.

After a tracker+pid training (or fine-tuning) the plant it trained on, simulator or rig, runs the selection
set (task/typed.py) three times with the same seed: the PID alone (the policy with an empty evidence, which is
the PID bit for bit), the residual wherever its envelope lets it, and the residual gated by the evidence the
first two gave (model/evidence.py). If the gated controller scores worse than the PID over the set, the evidence
is emptied: the run's policy is then its PID. The evidence goes into the snapshot, so `play`, `eval` and the
rig run exactly what was checked.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import Config
from ..files import atomic_save_npz, atomic_write_json, load_npz
from ..model import evidence as EV
from ..model.acting import ActingPolicy
from .evaluate import SELECTION, evaluate_suite
from ..task.typed import SELECTION_STEPS, selection_trajectories
from .policy import SNAPSHOT, PolicyController, policy_from_run

SELECTION_FILE = "selection.json"
SELECTION_SEED_OFFSET = 500      # the selection passes' noise seed, away from the evaluations' (seed, seed + 100 k)


@dataclass
class Selection:
    evidence: EV.Evidence
    record: dict = field(default_factory=dict)     # per pass and kind: MSEs; the decision; the steps it cost


class _Recording(PolicyController):
    """A PolicyController that keeps every raw tau it acted on, per episode."""

    def __init__(self, policy, p_limit_kpa: float) -> None:
        self.taus: list[list[np.ndarray]] = []
        super().__init__(policy, p_limit_kpa)

    def reset(self) -> None:
        super().reset()
        self.taus.append([])

    def act(self, obs: np.ndarray, tau_raw: np.ndarray) -> np.ndarray:
        self.taus[-1].append(np.array(tau_raw, np.float64))
        return super().act(obs, tau_raw)


def build_evidence(logs_pid: list, logs_res: list, taus: list, cfg: Config, envelope: np.ndarray) -> EV.Evidence:
    """The paired evidence of two passes over the same trajectories; an episode a safe state cut is left out."""
    win, adv = [], []
    for lp, lr, tr in zip(logs_pid, logs_res, taus):
        if lp.stopped_by is not None or lr.stopped_by is not None or lp.n_steps != lr.n_steps or lp.n_steps < 2:
            continue
        e_pid = np.sum((lp.angle_deg - lp.target_deg) ** 2, axis=1)               # (T,)
        e_res = np.sum((lr.angle_deg - lr.target_deg) ** 2, axis=1)
        a = EV.paired_advantage(e_pid, e_res)                                     # (T-1,) one per action
        q = EV.windows(np.stack(tr[:a.size]), cfg, envelope)                         # (T-1, D)
        keep = EV.moving(q)                                                       # a still target has no residual
        win.append(q[keep])
        adv.append(a[keep])
    if not adv:
        return EV.Evidence(np.zeros((0, envelope.size), np.float32), np.zeros(0, np.float32))
    return EV.Evidence(np.concatenate(win), np.concatenate(adv))


def select_residual(cfg: Config, policy: ActingPolicy, seed: int, port: str | None = None,
                    log: Callable[[str], None] = print, limit_steps: int | None = None) -> Selection:
    """Run the three passes with `policy` (its evidence is replaced) on cfg's plant, or the rig at `port`."""
    if policy.ff_envelope is None:
        raise ValueError("select_residual: only a tracker+pid policy has a residual to select")
    p_lim = cfg.env.p_limit_kpa
    passes, logs = {}, {}

    def run(name: str, evidence, recording: bool = False):
        policy.evidence = evidence
        ctrl = _Recording(policy, p_lim) if recording else PolicyController(policy, p_lim)
        make = lambda c, run_dir=None, env=None: ctrl                                # noqa: E731
        make.label = name
        logs[name] = []
        res = evaluate_suite(cfg, make, SELECTION, seed=seed, port=port, logs=logs[name], limit_steps=limit_steps)
        passes[name] = res
        log(f"selection: {name} {res['mean']:.3f} deg^2 over {res['trajectories_completed']} trajectories"
            if res["mean"] is not None else f"selection: {name} stopped by {res['stopped_by']}")
        return ctrl

    empty = EV.Evidence(np.zeros((0, policy.ff_envelope.size), np.float32), np.zeros(0, np.float32))
    n = sum(len(ts) for ts in selection_trajectories(0.0, 60.0).values())
    steps = 3 * n * ((SELECTION_STEPS if limit_steps is None else min(limit_steps, SELECTION_STEPS)) - 1)
    log(f"selection: where the residual beats its PID, {n} trajectories x 3 passes (PID, residual, gated), "
        f"{steps} steps, {steps * cfg.env.control_period_s / 60:.1f} min of control time")
    ev, stop = empty, None
    for name in ("pid", "residual", "gated"):       # a safe state latches until the operator re-arms: no next pass
        if name == "residual":
            rec = run(name, None, recording=True)
            ev = build_evidence(logs["pid"], logs["residual"], rec.taus[-len(logs["residual"]):], cfg,
                                policy.ff_envelope)
        else:
            run(name, empty if name == "pid" else ev)
        stop = passes[name].get("stopped_by")
        if stop:
            break
    pid_mean, gated_mean = passes["pid"]["mean"], passes.get("gated", {}).get("mean")
    keep = not stop and pid_mean is not None and gated_mean is not None and gated_mean <= pid_mean
    decision = ("the residual where the evidence says it wins" if keep else
                f"the PID everywhere: the selection was stopped by {stop}" if stop else
                "the PID everywhere: gated, the residual did not beat it over the selection set")
    log(f"selection: {decision} ({ev.advantage.size} evidence steps)")
    record = {"decision": "gated" if keep else "pid", "stopped_by": stop, "evidence_steps": int(ev.advantage.size),
              "steps": int(sum(p["steps_completed"] for p in passes.values())), "measured": passes["pid"]["measured"],
              "seed": seed, **{name: {"mean": p["mean"], "types": p.get("types", {})} for name, p in passes.items()}}
    return Selection(ev if keep else empty, record)


def select_run(run_dir: Path, cfg: Config | None = None, port: str | None = None, seed: int | None = None,
               log: Callable[[str], None] = print, limit_steps: int | None = None) -> Selection:
    """Select where the residual of run_dir's snapshot acts, on cfg's plant (the run's own by default) or the rig;
    the snapshot is rewritten with the evidence, atomically, and selection.json records the passes."""
    run_dir = Path(run_dir)
    policy, pcfg = policy_from_run(run_dir, cfg)
    seed = pcfg.train.seed + SELECTION_SEED_OFFSET if seed is None else int(seed)
    sel = select_residual(pcfg, policy, seed, port, log, limit_steps)
    path = run_dir / SNAPSHOT
    arrays = {k: v for k, v in load_npz(path).items() if not k.startswith("ff/evidence_")}
    arrays.update(sel.evidence.flat())
    atomic_save_npz(path, arrays)
    atomic_write_json(run_dir / SELECTION_FILE, sel.record)
    return sel
