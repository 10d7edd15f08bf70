"""Where Tracker's error comes from, per trajectory type, beside the PID tuned for the same plant and fitting.

    OPENBLAS_NUM_THREADS=1 python benchmarks/error_split.py --run RUN [--passes 2] [--json OUT.json]

RUN is a trained run (config.json and snapshot.npz); the evaluation uses its own config (plant,
participant, fitting, a user's range and limit). The tuned PID is the one tuned for that config
(the shipped gains when they were tuned for it, else tune-pid's procedure, run once and kept in
RUN/error-split-pid/). Both drive the same seeded trajectories of five types inside the target range:
steps (a staircase), holds (a constant target, scored after a 2 s approach), slow reaches (slow
minimum-jerk moves), ramps (a 10 deg/s triangle) and fast sines (1.5 s period).

Per type and controller, the MSE against the measured angle (the product's figure) is split exactly:
    MSE = sensor + offset^2 + lag + oscillation
- sensor: measured-angle MSE - true-angle MSE (the simulator's sensor error; below 0 when the sensor's error
  runs against the tracking error, e.g. a sensor bias the controller steers on); the rest is of the true angle;
- offset^2: the squared mean error (a steady offset; signed, in deg, beside it);
- lag: what delaying the target by the best d in [-0.5, 2] s removes from the error's variance (a phase
  lag, a slow rise after a step; d < 0: the angle leads). On one constant-speed ramp a lag is a constant
  error, i.e. offset: the ramps here are triangles, whose turns make a lag change sign;
- oscillation: the variance that no delay explains (overshoot, ringing, jitter).
For the policy it also separates the model's error from the policy's: "in model" is the MSE the
policy reaches in its own world model (closed loop in imagination from the first observation, the
prior's mode each step, the trajectory's tau), i.e. the task as the actor was trained on it. Plant
MSE far above it is model error (the model's dynamics are not the plant's under this policy); an
in-model MSE as high as the plant's is policy error (the actor does not track even in its model).
The tuned PID runs the same closed loop in the same model, fed the decoded observation: where it
tracks better there and earns more of the actor's own training reward (the paper's reward of the
decoded observation), the model affords a better controller than the actor found.
"belief" is the posterior's decoded angle - the true angle along the plant episode (mean and RMS).
The most pressure each controller commanded per muscle, against the limit, shows an action range
left unused. The ratio Tracker / PID per type is the issue's "no type worse than 1.5x" figure.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from tracker_lite.config import ConfigError, load_config
from tracker_lite.control import GAINS_FILE, shipped_gains_path
from tracker_lite.control.tune import same_fitting, tune_pid
from tracker_lite.envs.tracking import TrackingEnv
from tracker_lite.envs.spaces import kpa_to_action
from tracker_lite.files import atomic_write_json
from tracker_lite.hw.factory import make_env_for
from tracker_lite.model import actor_critic as AC
from tracker_lite.model import world_model as WM
from tracker_lite.nn import distributions as D
from tracker_lite.nn.layers import mlp_forward
from tracker_lite.run.controllers import build_controller
from tracker_lite.run.policy import PolicyController, policy_from_run
from tracker_lite.run.driver import run_episode
from tracker_lite.task.reward import reward_parts
from tracker_lite.task.tau import tau_windows
from tracker_lite.task.trajectory import PERIOD_S
from tracker_lite.task.typed import HOLD_APPROACH, typed_trajectories



# ----------------------------------------------------------------------------------- the split
def _delayed(target: np.ndarray, d_steps: float) -> np.ndarray:
    """target(t - d), linearly interpolated, held at the ends; (T,)."""
    t = np.arange(len(target), dtype=np.float64)
    return np.interp(t - d_steps, t, target)


def split_error(measured, true, target, skip: int = 1, dt: float = PERIOD_S, lags_s=(-0.5, 2.0)) -> dict:
    """Exact split of the measured-angle MSE over steps skip..T-1: sensor + offset2 + lag + oscillation (deg^2).

    measured, true and target are (T,) angles of one joint. Without a true angle (NaN: a rig) sensor is 0
    and the rest is split on the measured angle.
    """
    m, x, r = (np.asarray(v, np.float64) for v in (measured, true, target))
    if not np.all(np.isfinite(x)):
        x = m
    grid = np.arange(lags_s[0], lags_s[1] + 1e-9, 0.05) / dt                    # candidate delays, steps
    grid = grid[np.argsort(np.abs(grid))]                                        # ties go to the smallest delay
    e0 = x[skip:] - r[skip:]                                                     # (T - skip,)
    spread = [float(np.var(x[skip:] - _delayed(r, d)[skip:])) for d in grid]
    k = int(np.argmin(spread))                                                   # grid[0] = 0: lag >= 0
    offset = float(e0.mean())
    measured_mse = float(np.mean((m[skip:] - r[skip:]) ** 2))
    return {"mse": measured_mse, "sensor": measured_mse - float(np.mean(e0 ** 2)), "offset2": offset ** 2,
            "lag": float(np.var(e0)) - spread[k], "oscillation": spread[k], "offset_deg": offset,
            "lag_s": float(grid[k] * dt)}


# ----------------------------------------------------------------------------------- the policy's side
class BeliefWatch(PolicyController):
    """The deployed policy, recording the posterior's decoded angle (deg) at every step."""

    def reset(self) -> None:
        super().reset()
        self.belief: list[float] = []

    def act(self, obs, tau_raw):
        p = super().act(obs, tau_raw)
        pol = self.agent
        feat = np.concatenate([self.carry["z"], self.carry["h"]], axis=-1)        # (1, feat)
        self.belief.append(float(mlp_forward(pol.wm["dec"], feat)[0][0, 0] * pol.cfg.task.angle_scale_deg))
        return p


def in_model(policy, traj, obs0, controller=None) -> tuple[np.ndarray, float, float]:
    """Closed loop in the policy's own world model from obs_0 (the prior's mode each step, the trajectory's tau):
    the run's actor, or `controller` (act(obs, tau) -> kPa) fed the decoded observation. Returns the angle reached (T,)
    deg, the mean per-step reward the actor is trained on (the paper's reward of the decoded observation) and its
    effort (pressure) part."""
    cfg, d, wm = policy.cfg, policy.d, policy.wm
    taus = tau_windows(traj, cfg.task.lookahead)                                  # (T, tau) raw
    o, _ = WM.model_inputs(np.asarray(obs0, np.float64)[None], taus[:1], cfg, policy.n_joints)
    h, z = WM.initial_state(1, d)
    a = np.zeros((1, d.act), np.float32)
    h, z = WM.obs_step(wm, d, h, z, a, o, np.ones(1, bool), None)                # posterior mode
    fitting = WM.acting_fitting(d, 1)                                           # (1, 1) or None
    n = policy.n_joints
    if controller is not None:
        controller.reset()
    obs = np.asarray(obs0, np.float64)                                            # (2n + m,) raw units
    out = np.empty((traj.n_steps, obs.size))
    out[0] = obs
    for k in range(traj.n_steps - 1):
        if controller is not None:
            a = kpa_to_action(controller.act(obs, taus[k]), cfg.env.p_limit_kpa)[None]
        else:
            tau = WM.model_inputs(obs[None], taus[k:k + 1], cfg, policy.n_joints)[1]
            raw = AC.actor_forward(policy.actor, cfg, n, np.concatenate([z, h], axis=-1), tau, policy.ff_envelope)[0]
            a = np.asarray(D.actor_mean(raw), np.float32)
        h, _ = WM.transition_forward(wm, h, z, a, fitting, d.gated_action)
        z = WM.onehot_mode(mlp_forward(wm["prior"], h)[0].reshape(1, d.groups, d.classes)).reshape(1, d.stoch)
        obs = WM.raw_obs(mlp_forward(wm["dec"], np.concatenate([z, h], axis=-1))[0][0], cfg, n)
        out[k + 1] = obs
    parts = reward_parts(out[1:, :n], traj.angle_deg[1:], out[1:, n:2 * n], traj.velocity_dps[1:], out[1:, 2 * n:], cfg.task)
    return out[:, 0], sum(parts.values()), parts["effort"]


# ----------------------------------------------------------------------------------- the run
def tuned_pid_dir(cfg, run: Path) -> Path | None:
    """None when the shipped gains were tuned for cfg's plant and fitting, else RUN/error-split-pid/ (tuned once)."""
    if same_fitting(json.loads(shipped_gains_path(cfg).read_text()), cfg):
        return None
    d = run / "error-split-pid"
    if not (d / GAINS_FILE).is_file() or not same_fitting(json.loads((d / GAINS_FILE).read_text()), cfg):
        print("error_split: tuning the PID for this plant and fitting ...", file=sys.stderr, flush=True)
        atomic_write_json(d / GAINS_FILE, tune_pid(cfg, lambda: make_env_for(cfg, seed=0), run_episode, log=lambda m: None))
    return d


def measure(cfg, run: Path, passes: int, seed: int) -> dict:
    """Per type and controller: the mean over episodes of the split, the pressures and (policy) model figures."""
    policy, pcfg = policy_from_run(run, cfg)
    gains = tuned_pid_dir(cfg, run)
    env = make_env_for(cfg, seed=seed)
    lo, hi = (float(v) for v in getattr(env, "angle_range_deg", (cfg.task.angle_min_deg, cfg.task.angle_max_deg)))
    tracking = TrackingEnv(env, cfg.task)
    ctrls = {"Tracker": BeliefWatch(policy, pcfg.env.p_limit_kpa),
             "tuned PID": build_controller("pid", cfg, run_dir=gains, env=env)}
    model_pid = build_controller("pid", cfg, run_dir=gains, env=env)             # its own state, for the model
    res: dict = {"range_deg": [lo, hi], "p_limit_kpa": float(env.p_limit_kpa),
                 "pid_gains": str(gains / GAINS_FILE) if gains else "shipped", "types": {}}
    for kind, trajs in typed_trajectories(lo, hi).items():
        skip = HOLD_APPROACH if kind == "holds" else 1
        row = {}
        for name, ctrl in ctrls.items():
            parts, extra = [], []
            for k in range(passes):
                for i, tr in enumerate(trajs):
                    log = run_episode(tracking, ctrl, tr, seed=seed + 100 * k + i)
                    s = split_error(log.angle_deg[:, 0], log.true_angle_deg[:, 0], log.target_deg[:, 0], skip)
                    s["p_max"] = np.nanmax(log.command_kpa, axis=0).tolist()
                    parts.append(s)
                    obs0 = np.concatenate([log.angle_deg[0], log.velocity_dps[0], log.pressure_kpa[0]])
                    im, r_model, r_effort = in_model(policy, tr, obs0, None if name == "Tracker" else model_pid)
                    x = {"in_model": split_error(im, im, tr.angle_deg[:, 0], skip)["mse"], "model_reward": r_model,
                         "model_effort": r_effort}
                    if name == "Tracker":
                        true = log.true_angle_deg[:, 0] if np.all(np.isfinite(log.true_angle_deg)) else log.angle_deg[:, 0]
                        b = np.asarray(ctrl.belief) - true[:len(ctrl.belief)]
                        x.update(belief_bias=float(b.mean()), belief_rms=float(np.sqrt(np.mean(b ** 2))))
                    extra.append(x)
            cell = {k: float(np.mean([p[k] for p in parts])) for k in parts[0] if k != "p_max"}
            cell["p_max"] = np.max([p["p_max"] for p in parts], axis=0).tolist()
            if extra:
                cell.update({k: float(np.mean([x[k] for x in extra])) for k in extra[0]})
            row[name] = cell
        res["types"][kind] = row
    close = getattr(env, "close", None)
    if close is not None:
        close()
    return res


def report(res: dict, command: str, run: Path) -> str:
    lim = res["p_limit_kpa"]
    lines = [f"Error split of {run} (targets {res['range_deg'][0]:.1f}..{res['range_deg'][1]:.1f} deg, limit {lim:g} "
             f"kPa; tuned PID gains: {res['pid_gains']}); deg^2 unless said, the mean over episodes", "",
             "| type | controller | MSE | sensor | offset^2 | lag | oscillation | offset [deg] | lag [s] | max p flex / ext "
             "[kPa] | in model | model reward (effort) [1e-3/step] | belief bias / rms [deg] |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for kind, row in res["types"].items():
        for name, c in row.items():
            belief = f"{c['belief_bias']:+.2f} / {c['belief_rms']:.2f}" if "belief_bias" in c else "-"
            pol = f"{c['in_model']:.2f} | {1e3 * c['model_reward']:.2f} ({1e3 * c['model_effort']:.2f}) | {belief}"
            lines.append(f"| {kind} | {name} | {c['mse']:.2f} | {c['sensor']:+.2f} | {c['offset2']:.2f} | {c['lag']:.2f} | "
                         f"{c['oscillation']:.2f} | {c['offset_deg']:+.2f} | {c['lag_s']:.2f} | "
                         f"{c['p_max'][0]:.0f} / {c['p_max'][1]:.0f} | {pol} |")
    ratios = {k: r["Tracker"]["mse"] / r["tuned PID"]["mse"] for k, r in res["types"].items()}
    worst = max(ratios, key=ratios.get)
    lines += ["", "Tracker / tuned PID per type: " + ", ".join(f"{k} {v:.3g}" for k, v in ratios.items())
              + f"; worst {worst} {ratios[worst]:.3g} (the target: no type above 1.5)"]
    model = {k: 1 - r["Tracker"]["in_model"] / max(r["Tracker"]["mse"] - r["Tracker"]["sensor"], 1e-9)
             for k, r in res["types"].items()}
    lines += ["Share of Tracker's true-angle MSE the world model does not see (1 - in-model / plant; near 1: model "
              "error, near 0 or below: policy error): " + ", ".join(f"{k} {v:+.2f}" for k, v in model.items())]
    better = {k: r["tuned PID"]["model_reward"] > r["Tracker"]["model_reward"] for k, r in res["types"].items()}
    lines += ["In Tracker's own world model, scored by its own training reward, the tuned PID does better than the "
              f"actor on {sum(better.values())} of {len(better)} types"
              + (f" ({', '.join(k for k, v in better.items() if v)}): there the actor has not found the controller its "
                 "model affords (an actor-critic limit, not a model one)" if any(better.values()) else "")]
    lines += ["", f"command: {command}"]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="trained run (config.json, snapshot.npz)")
    ap.add_argument("--passes", type=int, default=1, help="passes over the typed trajectories (sensor-noise seeds)")
    ap.add_argument("--seed", type=int, default=100, help="simulator seed of the first episode")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures as JSON")
    a = ap.parse_args()
    if a.passes < 1:
        ap.error("--passes must be >= 1")
    try:
        cfg = load_config(a.run / "config.json")
    except (OSError, ConfigError) as e:        # a run of another version, or no run: one line, not a traceback
        ap.error(f"{a.run}: {e}")
    res = measure(cfg, a.run, a.passes, a.seed)
    command = "OPENBLAS_NUM_THREADS=1 python benchmarks/error_split.py " + " ".join(sys.argv[1:])
    if a.json is not None:
        atomic_write_json(a.json, dict(res, command=command))
    print(report(res, command, a.run))


if __name__ == "__main__":
    main()
