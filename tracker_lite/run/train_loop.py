"""The synchronous training loop: collect a step, train when due, evaluate, checkpoint.

Used for fast simulator runs and tests; the threaded collector/learner runtime shares its
pieces (episode stepping, checkpoints, evaluation). Everything a run writes lives in its run
directory: config.json, metrics.jsonl, episodes/*.npz, checkpoints/, snapshot.npz, eval-*/.
"""
from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..config import Config, save_config
from ..control import build_controller
from ..envs import factory
from ..envs.tracking import TrackingEnv
from ..files import DamagedFileError, append_jsonl, atomic_write_json
from ..model.agent import Agent, action_to_kpa, kpa_to_action
from ..task.generate import training_set
from ..task.reward import reward as task_reward
from .explore import NoisyController, RandomPressures
from .policy import SNAPSHOT, PolicyController, save_snapshot
from .replay import ChunkWriter, Replay
from .schedules import Every, Ratio, lr_scale

TRAIN_SET_SIZE = 200


def training_trajectories(cfg: Config, seed: int) -> list:
    """The seeded training-target set for the config's preset and angle range."""
    kind = "finger" if cfg.env.preset == "finger" else "manip"
    return training_set(np.random.default_rng([seed, 11]), kind, TRAIN_SET_SIZE, cfg.env.episode_steps + 1,
                        cfg.task.angle_min_deg, cfg.task.angle_max_deg)


def first_step(obs: np.ndarray, info: dict, cfg: Config, n: int, m: int) -> dict:
    """Replay row of an episode's first step: zero action, r_0 vs target_0, tau_{-1} = targets 0..l-1."""
    target = np.concatenate([info["target_deg"], info["target_dps"]])           # (2n,)
    tau = np.asarray(info["tau"], np.float64)
    tau_prev = np.concatenate([target, tau[:-2 * n]])
    r = task_reward(obs[:n], info["target_deg"], obs[n:2 * n], info["target_dps"], obs[2 * n:], cfg.task)
    return step_row(obs, np.zeros(m), float(r), target, tau, tau_prev, True, False)


def step_row(obs, action, reward, target, tau, tau_prev, is_first, is_last) -> dict:
    return {"obs": np.asarray(obs, np.float32), "action": np.asarray(action, np.float32),
            "reward": np.float32(reward), "target": np.asarray(target, np.float32),
            "tau": np.asarray(tau, np.float32), "tau_prev": np.asarray(tau_prev, np.float32),
            "is_first": np.bool_(is_first), "is_last": np.bool_(is_last)}


@dataclass
class Progress:
    """Counters of a run, saved with each checkpoint."""

    env_steps: int = 0
    episodes: int = 0
    last_eval_mse: float = float("nan")
    history: list = field(default_factory=list)


def prefill_behaviour(cfg: Config, env, episode: int, rng: np.random.Generator):
    """Alternate random pressures and a noisy PID (the issue's exploratory prefill)."""
    p_lim = cfg.env.p_limit_kpa
    if episode % 2 == 0:
        return RandomPressures(rng, env.n_muscles, p_lim)
    return NoisyController(build_controller("pid", cfg, env=env), rng, p_lim, sigma=0.15)


class MeanActing:
    """Which of the agent's training episodes act with the deployed policy's mean (train.mean_action_share).

    Its own random stream, drawn only when the share is above 0, so runs without it are unchanged.
    """

    def __init__(self, share: float, seed: int) -> None:
        self.share, self.rng = float(share), np.random.default_rng([seed, 11])

    def next_episode(self) -> bool:
        """True: this episode acts with the mean action (no acting noise); False: it samples."""
        return self.share > 0 and bool(self.rng.random() < self.share)


def evaluate_policy(cfg: Config, agent: Agent, run_dir: Path | None, seed: int, limit_steps: int | None = None) -> dict:
    """Evaluate the policy's mean action on the preset's suite; returns evaluate_suite's dict."""
    from .evaluate import evaluate_suite
    suite = "finger" if cfg.env.preset == "finger" else "manip"
    make = lambda c, run_dir=None, env=None: PolicyController(agent, cfg.env.p_limit_kpa)
    return evaluate_suite(cfg, make, suite, seed=seed, run_dir=run_dir, limit_steps=limit_steps)


class Checkpoints:
    """`checkpoints/ckpt-<steps>.npz` + `.json` (progress), the last `keep` kept; load skips damaged ones."""

    def __init__(self, run_dir: Path, keep: int) -> None:
        self.dir, self.keep = Path(run_dir) / "checkpoints", keep

    def save(self, agent: Agent, progress: Progress) -> Path:
        self.dir.mkdir(parents=True, exist_ok=True)
        path = agent.save(self.dir / f"ckpt-{progress.env_steps:08d}.npz")
        atomic_write_json(path.with_suffix(".json"), {"env_steps": progress.env_steps, "episodes": progress.episodes,
                                                      "updates": agent.updates,
                                                      "last_eval_mse": None if np.isnan(progress.last_eval_mse) else progress.last_eval_mse})
        for old in sorted(self.dir.glob("ckpt-*.npz"))[:-self.keep]:
            old.unlink(missing_ok=True)
            old.with_suffix(".json").unlink(missing_ok=True)
        return path

    def restore_latest(self, agent: Agent, log: Callable[[str], None]) -> Progress | None:
        for path in sorted(self.dir.glob("ckpt-*.npz"), reverse=True):
            try:
                agent.restore(path)
                meta = json.loads(path.with_suffix(".json").read_text())
            except (DamagedFileError, ValueError, OSError, KeyError) as e:
                log(f"skipping damaged checkpoint {path.name}: {e}")
                continue
            mse = meta.get("last_eval_mse")
            return Progress(int(meta["env_steps"]), int(meta["episodes"]), float("nan") if mse is None else mse)
        return None


def _default_log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def train(cfg: Config, run_dir: Path, resume: bool = False, port: str | None = None,
          minutes: float | None = None, log: Callable[[str], None] = _default_log,
          eval_limit_steps: int | None = None) -> dict:
    """Train Tracker synchronously on the simulator (or a rig via `port`); returns a summary dict."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    save_config(cfg, run_dir)
    seed, tc = cfg.train.seed, cfg.train
    rng = np.random.default_rng([seed, 3])
    trajs = training_trajectories(cfg, seed)
    env = factory.make_env_for(cfg, port=port, seed=seed)
    n, m = int(env.n_joints), int(env.n_muscles)
    tracking = TrackingEnv(env, cfg.task)
    replay = Replay(run_dir / "episodes", tc.replay_capacity, seed, tc.recent_fraction)
    for s in replay.skipped:
        log(f"replay: skipped damaged file {s}")
    agent = Agent(cfg, trajs, n, m, seed=seed)
    ckpts = Checkpoints(run_dir, tc.keep_checkpoints)
    progress = Progress()
    if resume:
        restored = ckpts.restore_latest(agent, log)
        if restored is not None:
            progress = restored
            log(f"resumed at {progress.env_steps} env steps, {agent.updates} updates; replay holds {replay.steps} steps "
                f"in {len(replay.chunks)} chunks")
        else:
            log("no checkpoint to resume from: starting fresh (replay kept)")
    ratio = Ratio(tc.train_ratio, tc.prefill_steps, progress.env_steps, agent.updates)   # counted from a resume
    evals, saves, prints = Every(tc.eval_every, progress.env_steps), Every(tc.checkpoint_every, progress.env_steps), Every(max(50, tc.steps // 100), progress.env_steps)
    t_start, steps_start = time.monotonic(), progress.env_steps
    deadline = None if minutes is None else t_start + 60 * minutes
    writer = ChunkWriter(replay, tc.chunk_len)
    mean_acting = MeanActing(tc.mean_action_share, seed)
    last_metrics: dict = {}
    try:
        while progress.env_steps < tc.steps and (deadline is None or time.monotonic() < deadline):
            traj = trajs[int(rng.integers(len(trajs)))]
            obs, info = tracking.reset(seed=int(rng.integers(2**31)), options={"trajectory": traj})
            writer.add(first_step(obs, info, cfg, n, m))
            prefill = progress.env_steps < tc.prefill_steps
            behaviour = prefill_behaviour(cfg, env, progress.episodes, rng) if prefill else None
            if behaviour is not None:
                behaviour.reset()
            explore = prefill or not mean_acting.next_episode()
            carry = agent.init_state(1)
            truncated = False
            while not truncated:
                tau_prev = info["tau"]
                if behaviour is not None:
                    a_kpa = behaviour.act(obs, info["tau"])
                else:
                    carry, a = agent.act(carry, obs[None], info["tau"][None], explore=explore)
                    a_kpa = action_to_kpa(a[0], cfg.env.p_limit_kpa)
                obs, r, _, truncated, info = tracking.step(a_kpa)
                target = np.concatenate([info["target_deg"], info["target_dps"]])
                writer.add(step_row(obs, kpa_to_action(a_kpa, cfg.env.p_limit_kpa), r, target, info["tau"],
                                    tau_prev, False, truncated))
                progress.env_steps += 1
                due = ratio.due(progress.env_steps, agent.updates)
                if due and agent.updates == 0 and replay.num_windows(tc.seq_len) and tc.pretrain_updates:
                    log(f"prefill done ({replay.steps} steps): {tc.pretrain_updates} world-model updates first")
                    agent.pretrain(lambda: replay.sample(tc.batch, tc.seq_len), tc.pretrain_updates)
                for _ in range(due):
                    if replay.num_windows(tc.seq_len) == 0:
                        break
                    agent.lr_scale = lr_scale(tc, progress.env_steps)
                    last_metrics = agent.train(replay.sample(tc.batch, tc.seq_len))
                if evals(progress.env_steps) and agent.updates > 0:
                    res = evaluate_policy(cfg, agent, None, seed, eval_limit_steps)
                    progress.last_eval_mse = res["mean"]
                    append_jsonl(run_dir / "metrics.jsonl", {"step": progress.env_steps, "wall_time": time.time(),
                                                             "eval/mse_mean": res["mean"], "eval/mse_std": res["std"]})
                if saves(progress.env_steps):
                    ckpts.save(agent, progress)
                    save_snapshot(agent, run_dir / SNAPSHOT, agent.updates, progress.env_steps)
                if prints(progress.env_steps):
                    _report(log, run_dir, progress, agent, last_metrics, t_start, steps_start, tc.steps, deadline)
                if progress.env_steps >= tc.steps:
                    break
            progress.episodes += 1
    except KeyboardInterrupt:
        log("interrupted: saving what was collected and a checkpoint")
        raise
    finally:
        writer.flush()
        ckpts.save(agent, progress)
        if agent.updates > 0:
            save_snapshot(agent, run_dir / SNAPSHOT, agent.updates, progress.env_steps)
        close = getattr(env, "close", None)
        if close is not None:
            close()
    res = evaluate_policy(cfg, agent, run_dir, seed, eval_limit_steps)
    summary = {"run_dir": str(run_dir), "env_steps": progress.env_steps, "updates": agent.updates,
               "wall_s": time.monotonic() - t_start, "eval_mse_mean": res["mean"], "eval_mse_std": res["std"],
               "eval": res}
    append_jsonl(run_dir / "metrics.jsonl", {"step": progress.env_steps, "wall_time": time.time(),
                                             "eval/mse_mean": res["mean"], "eval/mse_std": res["std"], "final": True})
    atomic_write_json(run_dir / "summary.json", summary)
    return summary


def _report(log, run_dir, progress, agent, metrics, t_start, steps_start, total, deadline) -> None:
    elapsed = time.monotonic() - t_start
    sps = (progress.env_steps - steps_start) / max(elapsed, 1e-9)
    left = (total - progress.env_steps) / max(sps, 1e-9)
    if deadline is not None:
        left = min(left, deadline - time.monotonic())
    rec = {"step": progress.env_steps, "wall_time": time.time(), "updates": agent.updates, "fps": sps}
    rec.update({k: float(v) for k, v in metrics.items()})
    append_jsonl(run_dir / "metrics.jsonl", rec)
    log(f"step {progress.env_steps}/{total}  {sps:.1f} env steps/s  updates {agent.updates}  "
        f"wm {metrics.get('wm/loss', float('nan')):.3f}  actor {metrics.get('actor/loss', float('nan')):.3f}  "
        f"critic {metrics.get('critic/loss', float('nan')):.3f}  eval MSE {progress.last_eval_mse:.1f}  "
        f"ETA {left / 60:.1f} min")
