"""The tracking task as a `gymnasium.Env` (install the `gym` extra), for trying other RL libraries on it.

    import gymnasium, tracker_lite.envs.gym_adapter          # the import registers the ids
    env = gymnasium.make("tracker_lite/Finger-v0")           # or "tracker_lite/Manip-v0"
    env = gymnasium.make("tracker_lite.envs.gym_adapter:tracker_lite/Finger-v0")   # the same, no import

The task is the one Tracker trains on (envs/tracking.py over the simulator):
  * observation (float32, raw units): [angle_deg (n), velocity_dps (n), pressure_kpa (m), tau_t (2*l*n)],
    tau_t the target angle and velocity of steps t+1..t+l (task/tau.py);
  * action (float32): m muscle commands in [-1, 1], mapped linearly to [0, env.p_limit_kpa] kPa
    (-1 vents a muscle), as the agent's actions are;
  * reward: the paper's (task/reward.py), scored against the target of the step the action leads to;
  * terminated is always False; truncated is True at the trajectory's last step;
  * reset(options={"trajectory": t}) runs the Trajectory or CSV path t (a typed path means the working
    directory first, then the shipped trajectories: "slow.csv"); without it, a target is drawn from the
    preset's seeded training set (as `tracker-lite train` draws them) with the env's np_random.
  * render_mode "rgb_array" draws the episode so far (target black, measured angle red); None draws nothing.

gymnasium 1.x has no plugin entry points, so the ids are registered (with entry_point pointing here) when
this module is imported, and the "module:id" form of `gymnasium.make` imports it by itself. The module
imports without gymnasium; `make_gym_env` and `register_envs` need it.
"""
from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config, EnvConfig, make_config
from ..task.suites import training_trajectories
from ..task.trajectory import Trajectory, load_csv
from .finger_env import make_env
from .tracking import TrackingEnv
import dataclasses
from ..resources import user_path

ENV_IDS = {"tracker_lite/Finger-v0": "finger", "tracker_lite/Manip-v0": "manip"}   # id -> config preset
RENDER_SIZE = (160, 320)             # (H, W) of an rgb_array frame

_CLASS = None


def _gymnasium():
    try:
        import gymnasium
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError("gymnasium is not installed: pip install 'tracker-lite[gym]'") from e
    return gymnasium


def _as_config(cfg: Any) -> Config:
    """A preset name, a Config or an EnvConfig (its preset's task ranges, this env section) -> Config."""
    if cfg is None or isinstance(cfg, str):
        return make_config(cfg or "finger")
    if isinstance(cfg, Config):
        return cfg
    if isinstance(cfg, EnvConfig):
        return dataclasses.replace(make_config(cfg.preset), env=cfg)
    raise TypeError(f"expected a preset name, a Config or an EnvConfig, got {type(cfg).__name__}")


def draw_set(cfg: Config, seed: int = 0) -> list[Trajectory]:
    """The config's seeded training targets (task/suites.py), one episode (episode_steps + 1 rows) each."""
    return list(_training_set(cfg, seed))


@functools.lru_cache(maxsize=8)
def _training_set(cfg: Config, seed: int) -> tuple[Trajectory, ...]:
    # generating the set takes about a second: vectorised envs and checkers build many instances
    return tuple(training_trajectories(cfg, seed))


def _frame(target: np.ndarray, measured: np.ndarray, lo: float, hi: float, size=RENDER_SIZE) -> np.ndarray:
    """(H, W, 3) uint8 strip chart of two (T,) angle series on a white ground, the range lo..hi deg."""
    H, W = size
    img = np.full((H, W, 3), 255, np.uint8)
    img[[0, -1], :] = img[:, [0, -1]] = 200                       # frame
    T = max(len(target), 2)
    xs = np.linspace(0, T - 1, 4 * W)                             # dense samples: lines without gaps
    for series, colour in ((target, (0, 0, 0)), (measured, (220, 30, 30))):
        if len(series) == 0:
            continue
        ys = np.interp(xs, np.arange(len(series)), series) if len(series) > 1 else np.full_like(xs, series[0])
        keep = xs <= len(series) - 1
        col = np.clip((xs[keep] / (T - 1) * (W - 1)).round().astype(int), 0, W - 1)
        row = np.clip(((hi - ys[keep]) / (hi - lo) * (H - 1)).round().astype(int), 0, H - 1)
        img[row, col] = colour
    return img


def _adapter_class():
    """Build (once) the gymnasium.Env subclass; gymnasium is imported only here."""
    global _CLASS
    if _CLASS is not None:
        return _CLASS
    gymnasium = _gymnasium()
    from gymnasium import spaces

    class TrackingTaskEnv(gymnasium.Env):
        """Track a target angle trajectory with an antagonistic McKibben pair (see the module docstring)."""

        metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

        def __init__(self, cfg: Any = "finger", render_mode: str | None = None,
                     trajectories: list[Trajectory] | None = None, **env_overrides: Any):
            if render_mode not in (None, *self.metadata["render_modes"]):
                raise ValueError(f"render_mode={render_mode!r}: choose None or 'rgb_array'")
            self.cfg = _as_config(cfg)
            if env_overrides:
                            self.cfg = dataclasses.replace(self.cfg, env=dataclasses.replace(self.cfg.env, **env_overrides))
            self.render_mode = render_mode
            self.sim = make_env(self.cfg.env, seed=0)
            self.task = TrackingEnv(self.sim, self.cfg.task)
            self.targets = list(trajectories) if trajectories else draw_set(self.cfg, self.cfg.train.seed)
            n, m, l = self.sim.n_joints, self.sim.n_muscles, self.cfg.task.lookahead
            o = self.sim.observation_space
            ang_lo, ang_hi = o.low[:n], o.high[:n]
            vel_lo, vel_hi = o.low[n:2 * n], o.high[n:2 * n]
            tau_lo = np.tile(np.concatenate([ang_lo, vel_lo]), l)                   # (2*l*n,)
            tau_hi = np.tile(np.concatenate([ang_hi, vel_hi]), l)
            self.observation_space = spaces.Box(np.concatenate([o.low, tau_lo]).astype(np.float32),
                                                np.concatenate([o.high, tau_hi]).astype(np.float32),
                                                dtype=np.float32)
            self.action_space = spaces.Box(-1.0, 1.0, shape=(m,), dtype=np.float32)
            self.p_limit_kpa = float(self.sim.p_limit_kpa)
            self._n = n
            self._history: tuple[list, list] = ([], [])

        def _obs(self, obs: np.ndarray, info: dict) -> np.ndarray:
            o = np.concatenate([np.asarray(obs, np.float64), info["tau"]])          # (2n + m + 2ln,)
            return np.clip(o, self.observation_space.low, self.observation_space.high).astype(np.float32)

        def _pick(self, options: dict) -> Trajectory:
            t = options.pop("trajectory", None)
            if t is None:
                return self.targets[int(self.np_random.integers(len(self.targets)))]
            if isinstance(t, Trajectory):
                return t
            if isinstance(t, (str, Path)):
                            return load_csv(user_path(t), self.sim.angle_range_deg, self.cfg.task.max_speed_dps,
                                n_joints=self._n)
            raise TypeError(f"options['trajectory'] must be a Trajectory or a CSV path, got {type(t).__name__}")

        def reset(self, *, seed: int | None = None, options: dict | None = None):
            super().reset(seed=seed)
            opts = dict(options or {})
            traj = self._pick(opts)
            sim_seed = int(self.np_random.integers(2 ** 31))       # the noise streams follow the env's seed
            obs, info = self.task.reset(seed=sim_seed, options={"trajectory": traj, **opts})
            self._history = ([float(info["target_deg"][0])], [float(obs[0])])
            return self._obs(obs, info), info

        def step(self, action):
            a = np.clip(np.nan_to_num(np.asarray(action, np.float64), nan=-1.0), -1.0, 1.0)
            obs, r, terminated, truncated, info = self.task.step((a + 1.0) * 0.5 * self.p_limit_kpa)
            self._history[0].append(float(info["target_deg"][0]))
            self._history[1].append(float(obs[0]))
            return self._obs(obs, info), float(r), bool(terminated), bool(truncated), info

        def render(self):
            if self.render_mode != "rgb_array":
                return None
            lo, hi = self.sim.angle_range_deg
            pad = 0.1 * (hi - lo)
            return _frame(np.array(self._history[0]), np.array(self._history[1]), lo - pad, hi + pad)

        def close(self):
            self.task.close()

    _CLASS = TrackingTaskEnv
    return _CLASS


def make_gym_env(cfg: Any = "finger", seed: int | None = None, render_mode: str | None = None,
                 trajectories: list[Trajectory] | None = None, **env_overrides: Any):
    """The task env for a preset name, Config or EnvConfig; `seed` seeds its first reset. Needs the `gym` extra."""
    env = _adapter_class()(cfg, render_mode=render_mode, trajectories=trajectories, **env_overrides)
    if seed is not None:
        env.reset(seed=seed)
    return env


def __getattr__(name: str):
    """`TrackingTaskEnv`, built on first use (so this module imports without gymnasium)."""
    if name == "TrackingTaskEnv":
        return _adapter_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def register_envs() -> None:
    """Register tracker_lite/Finger-v0 and tracker_lite/Manip-v0 with gymnasium (once)."""
    gymnasium = _gymnasium()
    for env_id, preset in ENV_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=f"{__name__}:TrackingTaskEnv", kwargs={"cfg": preset})


try:                                 # registered on import when gymnasium is there; silent when it is not
    import gymnasium as _gym_probe  # noqa: F401
except ImportError:                  # pragma: no cover - depends on the environment
    pass
else:
    register_envs()
