"""Evaluate a controller on a trajectory suite: per-trajectory MSE and mean +/- std (the paper's table)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import Config
from ..envs import factory
from ..envs.tracking import TrackingEnv
from ..files import atomic_write_json
from ..report.episode_log import write_episode_csv, write_episode_svg
from ..task.suites import load_suite, suite_for
from ..task.trajectory import Trajectory, clip_trajectory
from .controllers import build_controller
from .driver import run_episode
from .policy import PolicyController


def _truncate(traj: Trajectory, steps: int | None) -> Trajectory:
    if steps is None or steps >= traj.n_steps:
        return traj
    k = max(2, steps)
    return Trajectory(traj.name, traj.t_s[:k], traj.angle_deg[:k], traj.velocity_dps[:k], traj.joints,
                      traj.source, traj.resampled, traj.comment)


def evaluate_suite(cfg, controller_name_or_factory, suite_name: str, seed: int = 0, run_dir=None,
                   port: str | None = None, only: tuple[str, ...] = (), limit_steps: int | None = None,
                   controller_run_dir=None, logs: list | None = None) -> dict:
    """Run the controller over every trajectory of the suite; returns per-trajectory MSE, mean and std (ddof 0).

    `controller_name_or_factory` is a registry name ("pid") or a callable (cfg, run_dir, env) -> Controller.
    With `run_dir`, each episode's CSV log and SVG plot and results.json go to run_dir/eval-<suite>/.
    With `logs`, each episode's EpisodeLog is appended to it (in the suite's order).
    """
    env = factory.make_env_for(cfg, port=port, seed=seed)
    try:
        tracking = TrackingEnv(env, cfg.task)
        if callable(controller_name_or_factory):
            ctrl, label = controller_name_or_factory(cfg, run_dir=controller_run_dir, env=env), "custom"
        else:
            ctrl = build_controller(controller_name_or_factory, cfg, run_dir=controller_run_dir, env=env)
            label = controller_name_or_factory
        rng = getattr(env, "angle_range_deg", None)
        if getattr(env, "clip_suite_to_range", False):   # a calibrated user's env: the suite clipped to their range
            trajs = [clip_trajectory(t, *rng) for t in load_suite(suite_name, None, cfg.task.max_speed_dps)]
        else:
            trajs = load_suite(suite_name, rng, cfg.task.max_speed_dps)
        if only:
            unknown = set(only) - {t.name for t in trajs}
            if unknown:
                raise ValueError(f"suite {suite_name!r} has no trajectory {sorted(unknown)}: "
                                 f"it has {', '.join(t.name for t in trajs)}")
            trajs = [t for t in trajs if t.name in only]
        out_dir = None if run_dir is None else Path(run_dir) / f"eval-{suite_name}"
        rows = []
        for i, traj in enumerate(trajs):
            log = run_episode(tracking, ctrl, _truncate(traj, limit_steps), seed=seed + i)
            if logs is not None:
                logs.append(log)
            rows.append({"name": traj.name, "mse": log.mse, "rmse": log.rmse, "max_error": log.max_error,
                         "steps": log.n_steps, "total_reward": log.total_reward})
            if out_dir is not None:
                write_episode_csv(log, out_dir / f"{traj.name}.csv")
                write_episode_svg(log, out_dir / f"{traj.name}.svg", f"{suite_name}/{traj.name} ({label})")
    finally:
        close = getattr(env, "close", None)
        if close is not None:
            close()
    mses = np.array([r["mse"] for r in rows])
    results = {"suite": suite_name, "controller": label, "preset": cfg.preset, "env_preset": cfg.env.preset,
               "participant": cfg.env.participant, "seed": seed, "trajectories": rows,
               "mean": float(mses.mean()), "std": float(mses.std())}
    if out_dir is not None:
        atomic_write_json(out_dir / "results.json", results)
    return results


def evaluate_policy(cfg: Config, agent, run_dir: Path | None, seed: int, limit_steps: int | None = None) -> dict:
    """An agent's (or acting policy's) mean action on the preset's suite, on the simulator; evaluate_suite's dict."""
    make = lambda c, run_dir=None, env=None: PolicyController(agent, cfg.env.p_limit_kpa)   # noqa: E731
    return evaluate_suite(cfg, make, suite_for(cfg), seed=seed, run_dir=run_dir, limit_steps=limit_steps)


def _fmt(v: float) -> str:
    return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"


def format_table(results) -> str:
    """Markdown table in the paper's format: MSE (deg^2) per trajectory, then mean +/- std.

    `results` is one `evaluate_suite` result or a list of them (same suite): one column each.
    """
    cols = [results] if isinstance(results, dict) else list(results)
    r = cols[0]
    head = (f"suite {r['suite']} (preset {r['preset']}, env {r['env_preset']}/{r['participant']}, "
            f"seed {r['seed']}; std over trajectories, ddof 0)")
    lines = [head, "", "| MSE [deg^2] | " + " | ".join(c["controller"] for c in cols) + " |",
             "|---|" + "---|" * len(cols)]
    for k, row in enumerate(r["trajectories"]):
        lines.append(f"| {row['name']} | " + " | ".join(_fmt(c["trajectories"][k]["mse"]) for c in cols) + " |")
    lines.append("| **mean +/- std** | " + " | ".join(f"**{_fmt(c['mean'])} +/- {_fmt(c['std'])}**" for c in cols) + " |")
    return "\n".join(lines)
