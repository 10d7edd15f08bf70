"""Build the env a command runs on: the simulator, or the rig when a serial port is given."""
from __future__ import annotations


def make_env_for(cfg, port: str | None = None, seed: int | None = None):
    """The simulator (`tracker_lite.envs.make_env(cfg.env, seed)`) when port is None, else the rig on `port`."""
    if getattr(cfg.env, "user", ""):         # a calibrated user: their frame, range and limits (users/frame.py)
        from ..users.frame import make_user_env
        return make_user_env(cfg, port=port, seed=seed)
    if port is None:
        from . import make_env
        return make_env(cfg.env, 0 if seed is None else int(seed))
    try:
        from ..hw.rig_env import open_rig_env
    except ImportError as e:
        raise RuntimeError(f"cannot open the rig on {port}: the rig driver (tracker_lite.hw.rig_env) "
                           f"is not available ({e}); run without --port to use the simulator") from e
    from .safety import SafetyWrapper
    # The rig always runs under the safety supervisor (docs/protocol.md 4): clamps, ROM gate, VENT on
    # every trigger; link errors (port busy, no HELLO, ...) are RuntimeErrors with clear messages.
    return SafetyWrapper(open_rig_env(port, cfg))
