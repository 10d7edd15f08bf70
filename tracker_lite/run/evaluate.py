"""Evaluate a controller on a trajectory suite: per-trajectory MSE and mean +/- std (the paper's table)."""
from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np

from ..config import Config
from ..envs.tracking import TrackingEnv
from ..envs.user_frame import frame_record
from ..files import atomic_write_json
from ..hw import factory
from ..report.episode_log import write_episode_csv, write_episode_svg
from ..task.reward import mse as task_mse
from ..task.suites import load_suite, suite_for
from ..task.typed import TYPES, scored_from, selection_trajectories, typed_trajectories
from ..task.trajectory import Trajectory, clip_trajectory
from .controllers import build_controller, is_learned
from .driver import EpisodeInterrupted, run_episode
from .policy import PolicyController


TYPED = "typed"      # the suite name of the typed set (task/typed.py): per-type figures in the preset's range
SELECTION = "selection"    # the residual's evidence set (task/typed.py, selection_trajectories), typed likewise


class SuiteInterrupted(KeyboardInterrupt):
    """Ctrl-C / SIGTERM during a suite, after venting; `results` holds the trajectories collected (written)."""

    def __init__(self, results: dict):
        super().__init__("interrupted")
        self.results = results


def measured_where(cfg, port: str | None) -> str:
    """Where an evaluation ran: "on the rig at PORT" or "on the simulator, participant NAME"."""
    return f"on the rig at {port}" if port else f"on the simulator, participant {cfg.env.participant}"


def _truncate(traj: Trajectory, steps: int | None) -> Trajectory:
    if steps is None or steps >= traj.n_steps:
        return traj
    k = max(2, steps)
    return Trajectory(traj.name, traj.t_s[:k], traj.angle_deg[:k], traj.velocity_dps[:k], traj.joints,
                      traj.source, traj.resampled, traj.comment)


def evaluate_suite(cfg, controller_name_or_factory, suite_name: str, seed: int = 0, run_dir=None,
                   port: str | None = None, only: tuple[str, ...] = (), limit_steps: int | None = None,
                   controller_run_dir=None, logs: list | None = None, env=None,
                   after_step: Callable[[], bool] | None = None) -> dict:
    """Run the controller over every trajectory of the suite; returns per-trajectory MSE, mean and std (ddof 0).

    `controller_name_or_factory` is a registry name ("pid") or a callable (cfg, run_dir, env) -> Controller.
    With `run_dir`, each episode's CSV log and SVG plot and results.json go to run_dir/eval-<suite>/.
    With `logs`, each episode's EpisodeLog is appended to it (in the suite's order).
    With `env`, the suite runs on that already open env (a training run's rig, `port` naming it), which stays open;
    each trajectory's reset vents, settles and arms it as `eval --port`'s own rig env does. `after_step` returning
    False ends the suite (stopped_by "stop").
    """
    own = env is None
    env = factory.make_env_for(cfg, port=port, seed=seed) if own else env
    try:
        tracking = TrackingEnv(env, cfg.task)
        if callable(controller_name_or_factory):
            ctrl = controller_name_or_factory(cfg, run_dir=controller_run_dir, env=env)
            label = getattr(controller_name_or_factory, "label", "custom")       # the table's column name
        else:
            ctrl = build_controller(controller_name_or_factory, cfg, run_dir=controller_run_dir, env=env)
            label = controller_name_or_factory
        loaded = getattr(ctrl, "run_dir", None) or (controller_run_dir if is_learned(label) else None)
        rng = getattr(env, "angle_range_deg", None)
        kinds: dict[str, str] = {}
        if suite_name in (TYPED, SELECTION):              # generated inside the env's target range
            lo, hi = (float(v) for v in (rng if rng is not None else (cfg.task.angle_min_deg, cfg.task.angle_max_deg)))
            by_type = (typed_trajectories if suite_name == TYPED else selection_trajectories)(lo, hi)
            trajs = [t for ts in by_type.values() for t in ts]
            kinds = {t.name: k for k, ts in by_type.items() for t in ts}
        elif getattr(env, "clip_suite_to_range", False):   # a calibrated user's env: the suite clipped to their range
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
        rows, stop = [], None
        for i, traj in enumerate(trajs):
            try:
                log = run_episode(tracking, ctrl, _truncate(traj, limit_steps), seed=seed + i, after_step=after_step)
            except EpisodeInterrupted as e:
                log = e.log
            log.frame = frame_record(cfg)
            if logs is not None:
                logs.append(log)
            scores = (log.mse, log.rmse, log.max_error) if log.steps_completed else (None, None, None)
            rows.append({"name": traj.name, "mse": scores[0], "rmse": scores[1], "max_error": scores[2],
                         "steps": log.n_steps, "total_reward": log.total_reward, "stopped_by": log.stopped_by,
                         "steps_completed": log.steps_completed, "steps_planned": log.planned_steps})
            if getattr(ctrl, "last_gate", None) is not None:      # how much a residual acted on it (run/select.py)
                rows[-1]["residual_gate"] = float(ctrl.last_gate)
            if traj.name in kinds:                        # a hold is scored after its approach from rest
                skip = scored_from(kinds[traj.name])
                rows[-1].update(type=kinds[traj.name], mse=task_mse(log.angle_deg[skip:], log.target_deg[skip:])
                                if log.n_steps > skip else None)
            if out_dir is not None:
                write_episode_csv(log, out_dir / f"{traj.name}.csv")
                write_episode_svg(log, out_dir / f"{traj.name}.svg", f"{suite_name}/{traj.name} ({label})")
            if log.stopped_by is not None:      # a safe state latches (the operator re-arms): the suite ends here
                stop = log.stopped_by
                break
    finally:
        close = getattr(env, "close", None) if own else None
        if close is not None:
            close()
    done = [r for r in rows if r["stopped_by"] is None]     # the mean is over whole trajectories only
    mses = np.array([r["mse"] for r in done])
    results = {"suite": suite_name, "controller": label, "preset": cfg.preset, "env_preset": cfg.env.preset,
               "participant": cfg.env.participant, "seed": seed, "trajectories": rows,
               "mean": float(mses.mean()) if done else None, "std": float(mses.std()) if done else None,
               "stopped_by": stop, "trajectories_completed": len(done), "trajectories_planned": len(trajs),
               "steps_completed": int(sum(r["steps_completed"] for r in rows)),
               "steps_planned": int(sum(_truncate(t, limit_steps).n_steps - 1 for t in trajs)),
               "measured": measured_where(cfg, port), "policy_run": None if loaded is None else str(loaded)}
    if kinds:
        results["types"] = {k: float(np.mean([r["mse"] for r in done if r["type"] == k]))
                            for k in TYPES if any(r["type"] == k for r in done)}
    if out_dir is not None:
        atomic_write_json(out_dir / "results.json", results)
    if stop == "interrupted":
        raise SuiteInterrupted(results)
    return results


def evaluate_policy(cfg: Config, agent, run_dir: Path | None, seed: int, limit_steps: int | None = None,
                    port: str | None = None) -> dict:
    """An agent's (or acting policy's) mean action on the preset's suite, on the simulator or (`port`) the rig it
    trains on, opened afresh with the same settle and re-arm as `eval --port`; evaluate_suite's dict."""
    make = lambda c, run_dir=None, env=None: PolicyController(agent, cfg.env.p_limit_kpa)   # noqa: E731
    make.label = "tracker"
    return evaluate_suite(cfg, make, suite_for(cfg), seed=seed, run_dir=run_dir, limit_steps=limit_steps, port=port)


def _fmt(v: float) -> str:
    return f"{v:.3g}" if abs(v) < 100 else f"{v:.0f}"


def format_table(results) -> str:
    """Markdown table in the paper's format: MSE (deg^2) per trajectory, then mean +/- std.

    `results` is one `evaluate_suite` result or a list of them (same suite): one column each.
    """
    cols = [results] if isinstance(results, dict) else list(results)
    r = cols[0]
    head = (f"suite {r['suite']} (preset {r['preset']}, env {r['env_preset']}/{r['participant']}, "
            f"seed {r['seed']}; std over trajectories, ddof 0)"
            + (f", measured {r['measured']}" if r.get("measured") else ""))
    lines = [head, "", "| MSE [deg^2] | " + " | ".join(c["controller"] for c in cols) + " |",
             "|---|" + "---|" * len(cols)]
    for k, row in enumerate(r["trajectories"]):
        lines.append(f"| {row['name']} | " + " | ".join(_cell(c["trajectories"][k]) for c in cols) + " |")
    lines.append("| **mean +/- std** | " + " | ".join(
        f"**{_fmt(c['mean'])} +/- {_fmt(c['std'])}**" if c["mean"] is not None else "**none complete**"
        for c in cols) + " |")
    for kind in r.get("types", {}):
        lines.append(f"| type: {kind} | " + " | ".join(_fmt(c["types"][kind]) if kind in c.get("types", {}) else "-"
                                                       for c in cols) + " |")
    for c in cols:
        if c.get("stopped_by"):
            lines.append(f"\nstopped by {c['stopped_by']} after {c['trajectories_completed']} of "
                         f"{c['trajectories_planned']} trajectories ({c['steps_completed']} of {c['steps_planned']} "
                         "steps); the mean covers the complete trajectories only")
    return "\n".join(lines)


def _cell(row: dict) -> str:
    """A trajectory's MSE; a partial one (cut by a safe state) says so."""
    if row.get("mse") is None:
        return f"- (stopped by {row.get('stopped_by')} at step 0)"
    if row.get("stopped_by"):
        return f"{_fmt(row['mse'])} (partial: {row['steps_completed']} of {row['steps_planned']} steps)"
    return _fmt(row["mse"])
