"""From a profile to a config: the user's target range, limits and zero offset; trajectories clipped to the range."""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..config import Config, ConfigError, with_overrides
from ..task.trajectory import Trajectory, clip_trajectory, finite_difference_velocity  # noqa: F401 (re-exported)
from ..envs.plausibility import Response, fit_ramps
from ..envs.user_frame import frame_record  # noqa: F401 (callers import it from here too)
from .frame import hard_range_from
from .profile import MIN_RANGE_WIDTH_DEG, Profile, ordered_band

TARGET_MARGIN_DEG = 2.0     # targets stay this far inside the reachable range (full pressure is needed at its edge)


def target_range(profile: Profile, task_range: tuple[float, float]) -> tuple[float, float]:
    """The reachable range shrunk by the margin, intersected with the preset's task range (finger: 0..40 deg)."""
    lo = max(float(task_range[0]), profile.reachable_range_deg[0] + TARGET_MARGIN_DEG)
    hi = min(float(task_range[1]), profile.reachable_range_deg[1] - TARGET_MARGIN_DEG)
    if hi - lo < MIN_RANGE_WIDTH_DEG:
        raise ConfigError(f"user {profile.user!r}: the reachable range {profile.reachable_range_deg} deg leaves only "
                          f"[{lo:g}, {hi:g}] deg of the task range {list(task_range)} deg for targets; "
                          "recalibrate (a higher --max-kpa?) or check the glove")
    return float(lo), float(hi)


def profile_fitting(profile: Profile) -> int | None:
    """On the simulator: the fitting (env.reattach_seed, -1 the first) the profile's zero offset was measured in."""
    rig = profile.rig
    if rig.get("kind") != "simulator" or rig.get("reattach_seed") is None:
        return None
    return int(rig["reattach_seed"])


def check_fitting(cfg: Config, profile: Profile) -> None:
    """Refuse a simulated fitting other than the one the profile's zero offset belongs to.

    A zero offset is a property of one fitting of the glove: in another one it shifts every angle the policy sees
    (by degrees after a re-fitting), so the run would train or score in a frame that is not the finger's.
    """
    fit = profile_fitting(profile)
    if fit is None or fit == cfg.env.reattach_seed:
        return
    name = lambda f: "the first fitting" if f < 0 else f"re-fitting {f}"   # noqa: E731
    raise ConfigError(f"user {profile.user!r}: the profile's zero offset ({profile.zero_offset_deg:+.2f} deg) was "
                      f"measured in {name(fit)} of the simulated glove, but this run simulates "
                      f"{name(cfg.env.reattach_seed)}, where that offset is wrong; drop --reattach (the profile's "
                      f"fitting is the default), or re-measure the offset in that fitting with "
                      f"`tracker-lite finetune --user {profile.user} --reattach {cfg.env.reattach_seed}`"
                      + (" (the first fitting: `tracker-lite calibrate` again)" if cfg.env.reattach_seed < 0 else ""))


def apply_profile(cfg: Config, profile: Profile) -> Config:
    """`cfg` for this user: pressure limit, zero offset, target range; on the simulator, the profile's participant
    and the fitting its zero offset was measured in (`profile_fitting`)."""
    lo, hi = target_range(profile, (cfg.task.angle_min_deg, cfg.task.angle_max_deg))
    h_lo, h_hi = hard_range_from(profile.reachable_range_deg, (lo, hi))
    over = {"env.user": profile.user, "env.zero_offset_deg": float(profile.zero_offset_deg),
            "env.zero_offset_source": offset_source(profile),
            "env.p_limit_kpa": profile.p_limit, "task.angle_min_deg": lo, "task.angle_max_deg": hi,
            "env.hard_min_deg": h_lo, "env.hard_max_deg": h_hi}
    if profile.rate_limit_kpa_s is not None:
        over["env.rate_limit_kpa_s"] = float(profile.rate_limit_kpa_s)
    resp = profile_response(profile)
    if resp is not None:
        over.update({"env.response_gain_deg_per_kpa": resp.gain_deg_per_kpa, "env.response_dead_kpa": resp.dead_kpa,
                     "env.response_hysteresis_deg": resp.hysteresis_deg, "env.response_rest_deg": resp.rest_deg,
                     "env.response_extensor_gain_deg_per_kpa": resp.extensor_gain_deg_per_kpa,
                     "env.response_extensor_dead_kpa": resp.extensor_dead_kpa,
                     "env.response_noise_deg": resp.noise_deg if resp.noise_deg > 0 else 0.0})
    rig = profile.rig
    if rig.get("kind") == "simulator":
        if rig.get("preset") and rig["preset"] != cfg.env.preset:
            raise ConfigError(f"user {profile.user!r} was calibrated on the {rig['preset']} simulator, but the config "
                              f"uses {cfg.env.preset!r}: pass --preset {rig['preset']} (e.g. {rig['preset']}+debug)")
        if rig.get("participant"):
            over["env.participant"] = str(rig["participant"])
        fit = profile_fitting(profile)
        if fit is not None:
            over["env.reattach_seed"] = fit
    return with_overrides(cfg, over)


def profile_response(profile: Profile) -> Response | None:
    """The joint's calibrated response (envs/plausibility.py) from the profile's ramps, in the user's frame; None
    when the profile holds no usable ramps."""
    ramps = profile.measured.get("ramps") if isinstance(profile.measured, dict) else None
    try:
        resp = fit_ramps(ramps, float(profile.rest_angle_deg), float(max(profile.hysteresis_deg)),
                         *map(float, profile.reachable_range_deg))
    except (TypeError, KeyError, ValueError, IndexError):
        return None
    if not resp.gain_deg_per_kpa > 0:
        return None
    noise = reading_noise_deg(profile)
    return dataclasses.replace(resp, noise_deg=noise) if noise > 0 else resp


def reading_noise_deg(profile: Profile) -> float:
    """The angle reading's noise (deg) at the calibration's vented rests: the RMS of the first rest's std (10
    readings) and each rest band's (6 x 8 readings); 0 when the profile records none."""
    m = profile.measured
    rests = [m.get("first_rest")] + list(m.get("rests") or [])
    got = [r.get("std_deg" if i == 0 else "noise_deg") for i, r in enumerate(rests) if isinstance(r, dict)]
    got = [float(x) for x in got if isinstance(x, (int, float)) and math.isfinite(x) and x > 0]
    return float(math.sqrt(sum(x * x for x in got) / len(got))) if got else 0.0


def offset_source(profile: Profile) -> str:
    """Where a profile's zero offset comes from: the calibration or the last finetune re-zero, and how sure it is."""
    events = [h for h in profile.history if isinstance(h, dict) and h.get("event") == "finetune re-zero"]
    if events:
        last = events[-1]
        how = ("re-zeroed" if last.get("rezeroed", True) else "confirmed (kept)") + f" by finetune at {last.get('at')}"
    else:
        how = f"calibrated at {profile.created_at}" + (" with a goniometer reading (--rest-deg)"
                                                       if profile.measured.get("rest_reference") == "operator" else "")
    sure = (f", rest band {'..'.join(f'{x:.1f}' for x in ordered_band(*profile.rest_band_deg))} deg, centre +/- "
            f"{profile.rest_uncertainty_deg:.2f} deg" if profile.rest_band_deg is not None else ", one-sided rest")
    return f"calibration/{profile.user}.json: {how}{sure}"
