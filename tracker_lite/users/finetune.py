"""Fine-tuning after the glove was taken off and put on again (the paper's Table II workflow).

`finetune(user, ...)`:
1. loads the user's profile and the base run (the user's latest run under runs/<user>/, or a named one);
2. re-measures the sensor zero offset with a short vented rest (new offset = reading - the profile's
   resting angle) and records it in the profile;
3. starts a new run runs/<user>/finetune-<time>/ holding a copy of the base run's latest valid
   checkpoint (world model, actor, critic, optimiser states) and links to all of its replay
   episodes (the user's earlier experience stays sampleable; the base run is never written);
4. evaluates the base checkpoint's policy on the user's evaluation trajectories (finger suite
   clipped to the user's range) in the new fitting, trains `steps` more env steps (resuming the
   checkpoint), and evaluates the final checkpoint the same way; writes finetune.json with both MSEs.
"""
from __future__ import annotations

import json
import os
import shutil
import time
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import PRESETS, RENAMED_KEYS, Config, ConfigError, config_value, load_config, make_config, with_overrides
from ..envs.safety import SafeStateError
from ..hw.factory import make_env_for
from ..files import atomic_save_npz, atomic_write_json, load_npz
from ..model.agent import Agent
from ..model.fitting import widen_fitting_input
from ..model.world_model import Dims
from ..run.driver import training_trajectories
from ..run.evaluate import evaluate_suite
from ..control import GAINS_FILE
from ..run.controllers import residual_base
from ..run.policy import SNAPSHOT, PolicyController, policy_from_run, save_snapshot
from ..run.replay import mark_base_chunks
from ..run.select import SELECTION_FILE, select_run
from ..run.runtime import train_threaded
from ..run.train_loop import train
from .calibrate import rezero
from .profile import (MAX_ZERO_OFFSET_DEG, Profile, ProfileError, inside, load_profile, now_iso, save_profile)
from .ranges import apply_profile


def runs_root() -> Path:
    return Path(os.environ.get("TRACKER_LITE_RUNS", "runs"))


def user_runs_dir(user: str, root: Path | None = None) -> Path:
    """runs/<user>/ for a checked user name (verified to stay inside the runs root)."""
    return inside(runs_root() if root is None else root, user)


def latest_checkpoint(run_dir: Path) -> Path | None:
    """The newest checkpoint of a run with its progress file beside it."""
    found = [p for p in sorted((Path(run_dir) / "checkpoints").glob("ckpt-*.npz")) if p.with_suffix(".json").is_file()]
    return found[-1] if found else None


def checkpoint_steps(run_dir: Path) -> int | None:
    """Env steps of a run's newest checkpoint (None without one)."""
    ckpt = latest_checkpoint(run_dir)
    try:
        return None if ckpt is None else int(json.loads(ckpt.with_suffix(".json").read_text())["env_steps"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


class FinetuneInterrupted(KeyboardInterrupt):
    """Ctrl-C / SIGTERM during a fine-tune, after venting; `run_dir` keeps what was collected, `done` of `planned`
    fine-tuning env steps (None before the new run had a checkpoint)."""

    def __init__(self, run_dir: Path, stage: str, done: int | None, planned: int):
        super().__init__("interrupted")
        self.run_dir, self.stage, self.done, self.planned = run_dir, stage, done, planned


def latest_user_run(user: str, root: Path | None = None) -> Path | None:
    """The user's most recently checkpointed run under runs/<user>/ (None if there is none)."""
    base = user_runs_dir(user, root)
    runs = [d for d in base.glob("*/") if (d / "config.json").is_file() and latest_checkpoint(d) is not None]
    if not runs:
        return None
    return max(runs, key=lambda d: latest_checkpoint(d).stat().st_mtime)


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)            # replay files are never rewritten in place (atomic writes replace them)
    except OSError:
        shutil.copy2(src, dst)


def seed_run(base: Path, new: Path, user_gains: Path | None = None) -> dict:
    """Fill a new run dir with the base's latest checkpoint (copied) and its episodes (hard-linked).

    A tracker+pid base takes its residual's PID along; `user_gains` (the user's runs/NAME/pid_gains.json), when it
    exists and differs from the base's, replaces it: the user re-tuned the PID since, for this fitting.
    """
    ckpt = latest_checkpoint(base)
    if ckpt is None:
        raise FileNotFoundError(f"{base}: no checkpoint to fine-tune from (checkpoints/ckpt-*.npz)")
    (new / "checkpoints").mkdir(parents=True, exist_ok=True)
    (new / "episodes").mkdir(parents=True, exist_ok=True)
    for src in (ckpt, ckpt.with_suffix(".json")):      # fresh mtimes: the new run is the user's latest from now on
        shutil.copyfile(src, new / "checkpoints" / src.name)
    gains_from = None
    if (base / GAINS_FILE).is_file():                  # a tracker+pid run: the residual's PID goes with it
        retuned = user_gains is not None and user_gains.is_file() \
            and user_gains.read_bytes() != (base / GAINS_FILE).read_bytes()
        gains_from = user_gains if retuned else base / GAINS_FILE
        shutil.copyfile(gains_from, new / GAINS_FILE)
    episodes = sorted((base / "episodes").glob("*.npz"))
    for ep in episodes:
        _link_or_copy(ep, new / "episodes" / ep.name)
    mark_base_chunks(new / "episodes", [ep.name for ep in episodes])   # earlier fitting: model/fitting.py
    meta = json.loads(ckpt.with_suffix(".json").read_text(encoding="utf-8"))
    return {"checkpoint": ckpt.name, "env_steps": int(meta["env_steps"]), "episodes_linked": len(episodes),
            "gains_from": None if gains_from is None else str(gains_from)}


FINETUNE_KNOBS = ("finetune.this_fitting_share", "finetune.start_in_this_fitting", "finetune.fitting_input",
                  "finetune.fitting_gain", "model.lr", "ac.actor_lr", "ac.critic_lr", "ac.actor_ema",
                  "train.lr_final_fraction", "train.train_ratio")


def preset_knobs(preset: str) -> dict:
    """The fine-tune knobs (FINETUNE_KNOBS) that the preset's parts set; everything else stays the base run's."""
    make_config(preset)                                   # validates the preset names
    merged: dict = {}
    for name in (p for p in preset.split("+") if p):
        merged.update({k: v for k, v in PRESETS[name].items() if k in FINETUNE_KNOBS})
    return merged


def check_knobs(overrides: dict) -> dict:
    """Fine-tune overrides may set only FINETUNE_KNOBS: the rest (model sizes, task, limits) is the base run's."""
    overrides = {RENAMED_KEYS.get(k, k): v for k, v in overrides.items()}     # the keys' earlier names too
    bad = sorted(set(overrides) - set(FINETUNE_KNOBS))
    if bad:
        raise ConfigError(f"finetune --set {bad[0]}: fine-tuning keeps the base run's config; only "
                          f"{', '.join(FINETUNE_KNOBS)} may be set (train afresh to change the rest)")
    return dict(overrides)


def finetune_config(base_cfg: Config, profile: Profile, preset: str, steps: int | None, base_steps: int,
                    participant: str | None, reattach: int | None, zero_offset: float,
                    overrides: dict | None = None) -> tuple[Config, int]:
    """The base run's config (model, task, seed) for this user with the new offset and `steps` more env steps."""
    budget = int(steps) if steps is not None else make_config(preset).train.steps
    if budget < 1:
        raise ConfigError(f"--steps {budget}: must be >= 1")
    cfg = apply_profile(base_cfg, profile)
    if abs(cfg.env.p_limit_kpa - base_cfg.env.p_limit_kpa) > 1e-9:
        raise ConfigError(f"user {profile.user!r}: the profile's pressure limit {cfg.env.p_limit_kpa:g} kPa differs from "
                          f"the base run's {base_cfg.env.p_limit_kpa:g} kPa, which scales the policy's actions; "
                          "recalibrate with that --max-kpa or train afresh with `tracker-lite train --user`")
    over = {"env.zero_offset_deg": zero_offset, "train.steps": base_steps + budget,
            "train.lr_decay_steps": budget,                 # a learning-rate decay spans the fine-tune only
            "env.reattach_seed": -1 if reattach is None else int(reattach)}
    over.update(preset_knobs(preset))
    over.update(check_knobs(overrides or {}))
    if participant is not None:
        over["env.participant"] = participant
    return with_overrides(cfg, over), budget


def rezeroed_config(base_cfg: Config, profile: Profile, preset: str, steps: int | None, base_steps: int,
                    participant: str | None, reattach: int | None, overrides: dict | None = None,
                    port: str | None = None) -> tuple[Config, int, dict]:
    """The fine-tune's config with the zero offset re-measured in the current fitting; (cfg, budget, rezero's record).

    The profile is not written: `finetune` records the offset, benchmarks/table2.py --pid-only only scores in it.
    """
    probe, _ = finetune_config(base_cfg, profile, preset, steps, base_steps, participant, reattach, 0.0, overrides)
    raw = with_overrides(probe, {"env.user": "", "env.zero_offset_deg": 0.0})     # the raw sensor, no user frame
    env = make_env_for(raw, port=port, seed=raw.train.seed)
    try:
        z = rezero(env, profile)         # the rest band from both sides, re-zeroed only past what it explains
    finally:
        close = getattr(env, "close", None)
        if close is not None:
            close()
    if abs(z["zero_offset_deg"]) > MAX_ZERO_OFFSET_DEG:
        raise ProfileError(f"the vented rest now reads {z['reading_deg']:.1f} deg against the calibrated "
                           f"{profile.rest_angle_deg:.1f} deg: a zero offset of {z['zero_offset_deg']:.1f} deg is too "
                           f"large; re-seat the glove, or recalibrate with `tracker-lite calibrate --user {profile.user}`")
    cfg, budget = finetune_config(base_cfg, profile, preset, steps, base_steps, participant, reattach,
                                  z["zero_offset_deg"], overrides)
    return cfg, budget, z


REPEAT_SEED_STRIDE = 100          # repeat k runs trajectory i with simulator seed base + 100 k + i


def evaluate_checkpoint(cfg: Config, ckpt: Path, out: Path | None = None, limit_steps: int | None = None,
                        port: str | None = None, repeats: int = 1) -> dict:
    """A checkpoint's policy on the user's suite (finger suite clipped to their range), on the sim or the rig.

    The agent is restored fresh (its acting noise seeded from the checkpoint), so the same checkpoint
    always scores the same on the simulator: before and after are measured the same way. With
    `repeats` > 1 the suite is run that many times (other sensor-noise and acting-noise draws) and each
    trajectory's MSE is the mean over the repeats; `repeat_means` keeps each pass's suite mean, so the
    evaluation noise is visible beside the figure. A checkpoint holds no selection: a residual acts everywhere.
    """
    agent = checkpoint_agent(cfg, ckpt)
    return _evaluate(cfg, lambda: PolicyController(agent, cfg.env.p_limit_kpa), out, limit_steps, port, repeats)


def evaluate_deployed(cfg: Config, run_dir: Path, out: Path | None = None, limit_steps: int | None = None,
                      port: str | None = None, repeats: int = 1) -> dict:
    """The policy `play` and `eval` would use from run_dir (its snapshot.npz, with its residual's selection) on the
    user's suite in `cfg`'s fitting, scored as `evaluate_checkpoint` scores a checkpoint."""
    policy, pcfg = policy_from_run(run_dir, cfg)
    return _evaluate(cfg, lambda: PolicyController(policy, pcfg.env.p_limit_kpa), out, limit_steps, port, repeats)


def _evaluate(cfg: Config, controller: Callable[[], PolicyController], out: Path | None, limit_steps: int | None,
              port: str | None, repeats: int) -> dict:
    if repeats < 1:
        raise ValueError(f"repeats {repeats}: must be >= 1")
    suite = "finger" if cfg.env.preset == "finger" else "manip"
    make = lambda c, run_dir=None, env=None: controller()   # noqa: E731
    passes = [evaluate_suite(cfg, make, suite, seed=cfg.train.seed + REPEAT_SEED_STRIDE * k,
                             run_dir=out if k == 0 else None, port=port, limit_steps=limit_steps)
              for k in range(repeats)]
    if repeats == 1:
        return passes[0]
    rows = []
    for i, row in enumerate(passes[0]["trajectories"]):
        per = np.array([p["trajectories"][i]["mse"] for p in passes])          # (repeats,)
        rows.append(dict(row, mse=float(per.mean()), rmse=float(np.sqrt(per.mean())),
                         max_error=max(p["trajectories"][i]["max_error"] for p in passes),
                         mse_repeats=[float(x) for x in per]))
    mses = np.array([r["mse"] for r in rows])                                    # (n_trajectories,)
    return dict(passes[0], trajectories=rows, mean=float(mses.mean()), std=float(mses.std()), repeats=repeats,
                repeat_means=[float(p["mean"]) for p in passes])


def checkpoint_agent(cfg: Config, ckpt: Path) -> Agent:
    """The agent of a run's checkpoint (the run folder holds its residual's PID gains, if any)."""
    agent = Agent(cfg, training_trajectories(cfg, cfg.train.seed), 1, 2, seed=cfg.train.seed,
                  pid=residual_base(cfg, Path(ckpt).parent.parent))
    agent.restore(ckpt)
    return agent


def keep_better(cfg: Config, new: Path, before_ckpt: Path, before: dict, after: dict,
                base_run: Path | None = None) -> str:
    """Leave the better of before and after as the run's policy (by the fine-tune's own evaluation); "before"/"after".

    When before wins, the fine-tuned policy stays in the run folder as snapshot-finetuned.npz and its
    checkpoints move to finetuned-checkpoints/; snapshot.npz and checkpoints/ then hold the base policy in
    this fitting, so play, eval and the next finetune use it. With `base_run` (a residual, scored as deployed)
    snapshot.npz becomes a copy of its snapshot, evidence included, and selection.json its selection (the fine-tuned
    one goes aside as selection-finetuned.json): the very policy "before" measured.
    """
    if after["mean"] <= before["mean"]:
        return "after"
    snap = new / SNAPSHOT
    if snap.is_file():
        os.replace(snap, new / "snapshot-finetuned.npz")
    aside = new / "finetuned-checkpoints"
    aside.mkdir(exist_ok=True)
    for f in sorted((new / "checkpoints").glob("ckpt-*")):
        if f.stem != before_ckpt.stem:
            os.replace(f, aside / f.name)
    if base_run is not None:
        if (new / SELECTION_FILE).is_file():
            os.replace(new / SELECTION_FILE, new / "selection-finetuned.json")
        atomic_save_npz(snap, load_npz(base_run / SNAPSHOT))
        atomic_write_json(new / SELECTION_FILE, base_selection(base_run))
        return "before"
    agent = checkpoint_agent(cfg, before_ckpt)
    meta = json.loads(before_ckpt.with_suffix(".json").read_text(encoding="utf-8"))
    save_snapshot(agent, snap, agent.updates, int(meta["env_steps"]))
    return "before"


def base_selection(base: Path) -> dict:
    """The base run's selection record (selection.json, made in the base run's fitting), with where it is from."""
    path = base / SELECTION_FILE
    rec = json.loads(path.read_text(encoding="utf-8")) if path.is_file() else {"decision": "none"}
    return dict(rec, selected_in=str(base))


def score_record(res: dict) -> dict:
    """What finetune.json keeps of an evaluation: the figures, per trajectory, and each pass's mean."""
    return {k: res[k] for k in ("mean", "std", "trajectories", "repeat_means", "measured") if k in res}


def finetune(user: str, *, preset: str = "finetune", steps: int | None = None, minutes: float | None = None,
             base: Path | None = None, port: str | None = None, participant: str | None = None,
             reattach: int | None = None, run_dir: Path | None = None, eval_limit_steps: int | None = None,
             eval_repeats: int | None = None, overrides: dict | None = None,
             log: Callable[[str], None] = print) -> dict:
    """Re-zero, resume the user's policy in a new run, train, and return before/after MSEs (see module doc)."""
    profile = load_profile(user)
    base = Path(base) if base is not None else latest_user_run(user)
    if base is None:
        raise FileNotFoundError(f"user {user!r} has no trained run under {user_runs_dir(user)}: run "
                                f"`tracker-lite train --user {user}` first, or pass --base RUN")
    if not (base / "config.json").is_file() or latest_checkpoint(base) is None:
        raise FileNotFoundError(f"{base}: not a run with config.json and a checkpoint")
    base_cfg = load_config(base / "config.json")
    base_steps = int(json.loads(latest_checkpoint(base).with_suffix(".json").read_text())["env_steps"])

    # 1. re-measure the zero offset on the raw sensor (no user frame) in the current fitting
    cfg, budget, z = rezeroed_config(base_cfg, profile, preset, steps, base_steps, participant, reattach, overrides,
                                     port)
    log(f"zero offset re-measured: {z['message']}")

    # 2. the new run, seeded with the base's checkpoint and replay
    new = Path(run_dir) if run_dir is not None else user_runs_dir(user) / f"finetune-{time.strftime('%Y%m%d-%H%M%S', time.gmtime())}"
    if new.exists() and any(new.iterdir()):
        raise FileExistsError(f"{new}: exists and is not empty; choose another --run-dir")
    seeded = seed_run(base, new, user_runs_dir(user) / GAINS_FILE)
    if seeded["gains_from"] is not None:
        retuned = Path(seeded["gains_from"]).parent != base
        log(f"tracker+pid: the residual's PID is {seeded['gains_from']}"
            + (" (re-tuned since the base run)" if retuned else
               f" (the base run's; after a re-fitting, `tracker-lite tune-pid --user {user}` re-tunes it)"))
    if cfg.finetune.fitting_input:                      # the new fitting's input starts at zero: see world_model.py
        widen_fitting_input(new / "checkpoints" / seeded["checkpoint"], Dims.from_config(cfg))
    profile.zero_offset_deg = float(z["zero_offset_deg"])
    simulated = port is None and profile.rig.get("kind") == "simulator"
    fitting = {"reattach_seed": int(cfg.env.reattach_seed)} if simulated else {}    # the offset's fitting (ranges.py)
    profile.rig = {**profile.rig, **fitting}
    profile.updated_at = now_iso()
    profile.history.append({"at": profile.updated_at, "event": "finetune re-zero", "run": new.name,
                            "zero_offset_deg": profile.zero_offset_deg, "reading_deg": z["reading_deg"],
                            "rezeroed": z["rezeroed"], "shift_deg": z["shift_deg"], **fitting})
    save_profile(profile)
    log(f"fine-tuning {base} -> {new}: {budget} env steps after {base_steps} ({seeded['episodes_linked']} replay files kept)")

    # 3. before, train, after
    repeats = (1 if port is not None else 3) if eval_repeats is None else int(eval_repeats)
    residual = cfg.ac.controller == "tracker+pid"     # scored as deployed: each snapshot with its selection
    as_deployed = " (as deployed: the residual where its selection says, else its PID)" if residual else ""
    stage = "the evaluation before"
    try:
        if residual:
            before = evaluate_deployed(cfg, base, new / "before", eval_limit_steps, port, repeats)
        else:
            before = evaluate_checkpoint(cfg, new / "checkpoints" / seeded["checkpoint"], new / "before",
                                         eval_limit_steps, port, repeats)
        log(f"before fine-tuning: MSE {before['mean']:.2f} +/- {before['std']:.2f} deg^2 measured {before['measured']}"
            f"{as_deployed}")
        stage = "training"
        if port is None:
            summary = train(cfg, new, resume=True, minutes=minutes, log=log, eval_limit_steps=eval_limit_steps)
        else:                                       # the rig: collector and learner threads
            summary = train_threaded(cfg, new, resume=True, port=port, minutes=minutes, log=log,
                                     eval_limit_steps=eval_limit_steps)
        if summary.get("stopped_by"):               # evaluating would open the rig and re-arm it: the operator's call
            raise SafeStateError(summary["stopped_by"], f"fine-tuning stopped by {summary['stopped_by']} after "
                                 f"{summary['steps_completed']} of {summary['steps_planned']} steps; the rig is vented "
                                 f"and waits for the operator; no 'after' evaluation; {new} keeps the data and a "
                                 "checkpoint")
        stopped = summary.get("selection", {}).get("stopped_by")
        if stopped:                                 # the selection's safe state: the rig waits for its operator
            raise SafeStateError(stopped, f"the residual's selection was stopped by {stopped}; the rig is vented and "
                                 f"waits for the operator; no 'after' evaluation; {new} holds the fine-tuned policy "
                                 "as its PID (run `tracker-lite finetune` again, or select it on the rig)")
        stage = "the evaluation after"
        if residual:
            if "selection" not in summary:          # session.finish selects; a run that did not is selected here
                summary["selection"] = select_run(new, cfg, port, log=log, limit_steps=eval_limit_steps).record
            after = evaluate_deployed(cfg, new, new / "after", eval_limit_steps, port, repeats)
        else:
            after = evaluate_checkpoint(cfg, latest_checkpoint(new), new / "after", eval_limit_steps, port, repeats)
    except KeyboardInterrupt as e:                  # vented already; the new run keeps its data and a checkpoint
        done = checkpoint_steps(new)
        raise FinetuneInterrupted(new, stage, None if done is None else done - base_steps, budget) from e
    deployed = f" (the averaged actor, ac.actor_ema {cfg.ac.actor_ema:g})" if cfg.ac.actor_ema > 0 else ""
    log(f"after fine-tuning: MSE {after['mean']:.2f} +/- {after['std']:.2f} deg^2 measured {after['measured']}{deployed}"
        f"{as_deployed}")
    kept = keep_better(cfg, new, new / "checkpoints" / seeded["checkpoint"], before, after,
                       base if residual else None)
    log("kept the fine-tuned policy (after <= before)" if kept == "after" else
        f"kept the policy from before fine-tuning: it scored better in this fitting ({before['mean']:.2f} against "
        f"{after['mean']:.2f} deg^2); the fine-tuned one is in {new / 'snapshot-finetuned.npz'}")
    record = {"user": user, "base_run": str(base), "run_dir": str(new), "base_env_steps": base_steps,
              "finetune_env_steps": summary["env_steps"] - base_steps, "zero_offset_deg": profile.zero_offset_deg,
              "participant": cfg.env.participant, "reattach_seed": cfg.env.reattach_seed, "preset": preset,
              "eval_repeats": repeats, "residual_pid": seeded["gains_from"],
              "knobs": {k: config_value(cfg, k) for k in FINETUNE_KNOBS},
              "before": score_record(before), "after": score_record(after), "kept": kept}
    if residual:                                     # where the kept residual acts (run/select.py)
        record["scored"] = "deployed"
        record["selection"] = summary["selection"] if kept == "after" else base_selection(base)
    atomic_write_json(new / "finetune.json", record)
    return record
