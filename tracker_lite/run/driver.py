"""The one episode driver: every episode tracker-lite runs is stepped here.

`run_episode(tracking, controller, traj, seed)` resets the tracking env on a trajectory, lets the
controller choose a_t from (obs_t, tau_t), steps, and keeps everything in an `EpisodeLog`.
Training passes `replay=` (a ChunkWriter) to also get the episode's replay rows, and
`after_step=` to be called once per env step (the synchronous trainer runs its learner there, the
threaded collector counts steps and watches its stop event). `play`, `eval`, PID tuning and
diagnostic collection call it with a fixed controller. What differs between modes is who calls the
learner, never how a step is recorded.

Index convention (TrackingEnv, tracker_lite/envs/tracking.py, defines it; tests/run/test_driver.py
checks it): row t of an `EpisodeLog` is control step t: obs_t, the target of step t, the command a_t
sent at step t (NaN in the last row: nothing is sent after the last observation) and the reward r_t
that arrived with obs_t (NaN in row 0: reset gives no reward). The replay row of step t (see
replay.py) holds a_{t-1}, the pressure the device *applied* (after the safety supervisor's clamps),
scaled to [-1, 1]: the world model learns what the muscles received, not what was asked for.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..config import Config, TaskConfig
from ..envs.range_gate import GateParams, within
from ..envs.safety import safe_range
from ..envs.spaces import kpa_to_action
from ..task.reward import mse as task_mse
from ..task.reward import reward as task_reward
from ..task.suites import training_trajectories  # noqa: F401  (the training targets: run/'s callers import them here)
from ..task.trajectory import Trajectory
from .controllers import build_controller
from .explore import NoisyController, RandomPressures


@dataclass
class EpisodeLog:
    """Arrays of one episode; T rows (fewer if the env cut the episode short)."""

    name: str
    t_s: np.ndarray              # (T,)
    target_deg: np.ndarray       # (T, n)
    angle_deg: np.ndarray        # (T, n) measured
    velocity_dps: np.ndarray     # (T, n) measured
    true_angle_deg: np.ndarray   # (T, n) simulator truth (NaN on a rig)
    pressure_kpa: np.ndarray     # (T, m) measured
    command_kpa: np.ndarray      # (T, m) a_t; last row NaN
    reward: np.ndarray           # (T,) r_t; row 0 NaN
    planned_steps: int = 0       # steps the trajectory asked for (T_traj - 1)
    stopped_by: str | None = None   # None: ran to the trajectory's end; else the safe state, "stop", "interrupted"
    frame: dict | None = None    # a --user run's angle frame: zero offset and its source (users/ranges.py)

    @property
    def n_steps(self) -> int:
        return len(self.t_s)

    @property
    def steps_completed(self) -> int:
        """Control steps whose action reached the plant (rows after the first)."""
        return max(0, self.n_steps - 1)

    @property
    def mse(self) -> float:
        """Paper's MSE (deg^2): measured angle vs target over steps 1..T-1 (the ones an action reached)."""
        return task_mse(self.angle_deg[1:], self.target_deg[1:])

    @property
    def rmse(self) -> float:
        return float(np.sqrt(self.mse))

    @property
    def max_error(self) -> float:
        return float(np.max(np.abs(self.angle_deg[1:] - self.target_deg[1:])))

    @property
    def total_reward(self) -> float:
        return float(np.nansum(self.reward))


def step_row(obs, action, reward, target, tau, tau_prev, is_first, is_last) -> dict:
    """One replay row (replay.KEYS), in the replay's dtypes."""
    return {"obs": np.asarray(obs, np.float32), "action": np.asarray(action, np.float32),
            "reward": np.float32(reward), "target": np.asarray(target, np.float32),
            "tau": np.asarray(tau, np.float32), "tau_prev": np.asarray(tau_prev, np.float32),
            "is_first": np.bool_(is_first), "is_last": np.bool_(is_last)}


def first_row(obs: np.ndarray, info: dict, task: TaskConfig, n: int, m: int) -> dict:
    """Replay row of an episode's first step: zero action, r_0 vs target_0, tau_{-1} = targets 0..l-1."""
    target = np.concatenate([info["target_deg"], info["target_dps"]])           # (2n,)
    tau = np.asarray(info["tau"], np.float64)                                    # (2ln,)
    tau_prev = np.concatenate([target, tau[:-2 * n]])
    r = task_reward(obs[:n], info["target_deg"], obs[n:2 * n], info["target_dps"], obs[2 * n:], task)
    return step_row(obs, np.zeros(m), float(r), target, tau, tau_prev, True, False)


class EpisodeInterrupted(KeyboardInterrupt):
    """Ctrl-C / SIGTERM during an episode, raised after venting; `log` holds the rows collected so far."""

    def __init__(self, log: EpisodeLog):
        super().__init__("interrupted")
        self.log = log


def run_episode(tracking_env, controller, traj: Trajectory, seed: int | None = None, *,
                replay=None, p_limit_kpa: float | None = None,
                after_step: Callable[[], bool] | None = None) -> EpisodeLog:
    """Reset `tracking_env` on `traj`, drive it with `controller` until the end, return the log.

    replay: anything with `add(row)` (a ChunkWriter, a list's append wrapper) that receives the
      episode's replay rows; `p_limit_kpa` then scales the applied pressures to [-1, 1].
    after_step: called after every env step; returning False ends the episode there
      (`stopped_by` = "stop"). A safe state that truncates the episode sets `stopped_by` to its name.
    A SafeStateError raised by reset propagates to the caller. Ctrl-C / SIGTERM (KeyboardInterrupt) in the loop
    vents the env (if it can) and raises `EpisodeInterrupted` with the rows so far (`stopped_by` "interrupted").
    """
    n, m = int(tracking_env.n_joints), int(tracking_env.n_muscles)
    if replay is not None and p_limit_kpa is None:
        raise ValueError("run_episode(replay=...) needs p_limit_kpa to scale the applied pressures")
    T = traj.n_steps
    log = {k: np.full((T, w), np.nan) for k, w in (("angle", n), ("vel", n), ("true", n), ("target", n),
                                                    ("p", m), ("u", m))}
    rew = np.full(T, np.nan)
    controller.reset()
    begin = getattr(controller, "begin_trajectory", None)     # a controller that decides per target (run/policy.py)
    if begin is not None:
        begin(traj)
    obs, info = tracking_env.reset(seed=seed, options={"trajectory": traj})

    def record(t: int, obs, info) -> None:
        obs = np.asarray(obs, np.float64)
        log["angle"][t], log["vel"][t], log["p"][t] = obs[:n], obs[n:2 * n], obs[2 * n:2 * n + m]
        log["true"][t] = np.asarray(info.get("true_angle_deg", np.full(n, np.nan)), np.float64)
        log["target"][t] = info["target_deg"]

    record(0, obs, info)
    if replay is not None:
        replay.add(first_row(obs, info, tracking_env.task_cfg, n, m))
    t, truncated, stopped_by = 0, False, None
    try:
        while not truncated:
            action = np.asarray(controller.act(obs, info["tau"]), np.float64)      # a_t from (obs_t, tau_t)
            log["u"][t] = action
            tau_prev = info["tau"]
            obs, r, _, truncated, info = tracking_env.step(action)                 # obs_{t+1}, r_{t+1}
            t += 1
            record(t, obs, info)
            rew[t] = r
            if replay is not None:
                applied = info.get("action_applied_kpa", action)                   # after the supervisor's clamps
                target = np.concatenate([info["target_deg"], info["target_dps"]])
                replay.add(step_row(obs, kpa_to_action(applied, p_limit_kpa), r, target, info["tau"], tau_prev,
                                    False, truncated))
            if "safe_state" in info:
                stopped_by = str(info["safe_state"])
            if after_step is not None and not after_step() and not truncated:
                stopped_by = "stop"
                break
    except KeyboardInterrupt:
        vent = getattr(tracking_env, "vent", None)
        if vent is not None:
            vent()
        log["u"][t] = np.nan                # an action sent without its observation is not in the log
        stopped_by = "interrupted"
    k = t + 1
    out = EpisodeLog(traj.name, traj.t_s[:k].copy(), log["target"][:k], log["angle"][:k], log["vel"][:k],
                     log["true"][:k], log["p"][:k], log["u"][:k], rew[:k], planned_steps=T - 1,
                     stopped_by=stopped_by)
    if stopped_by == "interrupted":
        raise EpisodeInterrupted(out) from None
    return out


# ---------------------------------------------------------------------- training behaviour
def prefill_behaviour(cfg: Config, env, episode: int, rng: np.random.Generator):
    """Exploratory prefill: random pressures on even episodes, a noisy tuned PID on odd ones."""
    p_lim = cfg.env.p_limit_kpa
    gate = range_envelope(env, p_lim)
    if episode % 2 == 0:
        return RandomPressures(rng, int(env.n_muscles), p_lim, envelope=gate)
    return NoisyController(build_controller("pid", cfg, env=env), rng, p_lim, sigma=0.15, envelope=gate)


def range_envelope(env, p_limit_kpa: float):
    """(obs, kPa) -> kPa inside the range gate's envelope for env's safe range (one joint, two muscles), or None."""
    if int(env.n_joints) != 1 or int(env.n_muscles) != 2:
        return None
    lo, hi = safe_range(env)
    params = getattr(env, "gate", None) or GateParams()
    return lambda obs, p: within(obs, p, lo, hi, p_limit_kpa, params)


def draw_episode(trajs: list, rng: np.random.Generator) -> tuple[Trajectory, int]:
    """The next training episode's target and simulator seed, from the run's stream."""
    traj = trajs[int(rng.integers(len(trajs)))]
    return traj, int(rng.integers(2**31))
