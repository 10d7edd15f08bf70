"""Build the env a command runs on: the simulator, or the rig when a serial port is given.

A config that names a calibrated user (`env.user`) gets the user's frame, range and limits
(envs/user_frame.py) from the config itself: `users.ranges.apply_profile` puts them there.
"""
from __future__ import annotations

import dataclasses

from ..envs import make_env
from ..envs.range_gate import for_preset
from ..envs.plausibility import Response, config_response, sim_response
from ..envs.safety import SafetyWrapper, sim_noise_deg
from ..envs.user_frame import UserFrame, user_ranges
from .rig_env import open_rig_env


def _shifted(r: Response, offset_deg: float) -> Response:
    """`r` in a frame `offset_deg` below the simulator's (the user's frame subtracts the zero offset)."""
    return dataclasses.replace(r, rest_deg=r.rest_deg - offset_deg, lo_deg=r.lo_deg - offset_deg,
                               hi_deg=r.hi_deg - offset_deg)


def make_env_for(cfg, port: str | None = None, seed: int | None = None):
    """The simulator (`tracker_lite.envs.make_env(cfg.env, seed)`) when port is None, else the rig on `port`.

    The rig always runs under the safety supervisor (docs/protocol.md 4): clamps, ROM gate, VENT on
    every trigger; link errors (port busy, no HELLO, ...) are RuntimeErrors with clear messages.
    """
    sim_seed = 0 if seed is None else int(seed)
    if cfg.env.user:
        off = float(cfg.env.zero_offset_deg)
        (lo, hi), safe = user_ranges(cfg)
        if port is None:
            frame = UserFrame(make_env(cfg.env, sim_seed), off, (lo, hi), safe)
            frame.response = config_response(cfg.env) or _shifted(
                sim_response(frame.env.sim, cfg.env.p_limit_kpa, noise_deg=sim_noise_deg(frame.env)), off)
            return frame
        rig = open_rig_env(port, cfg, angle_range_deg=(lo + off, hi + off), safe_range_deg=(safe[0] + off, safe[1] + off))
        frame = UserFrame(rig, off, (lo, hi), safe)
        frame.response = config_response(cfg.env)        # None: the supervisor's cautious generic response
        return SafetyWrapper(frame, gate=for_preset(cfg.env.preset))
    if port is None:
        return make_env(cfg.env, sim_seed)
    return SafetyWrapper(open_rig_env(port, cfg), gate=for_preset(cfg.env.preset))   # a rig names no plant
