"""A host in its own process, for the frozen-host row (L10): `python host_proc.py PORT STEPS`.

Drives the rig at PORT through SafetyWrapper(RigEnv) with a constant policy and prints one line
per step ("step K"), "SAFE <reason> <message>" at a safe state, and "kept N" at the end.
"""
import sys

from tracker_lite.config import make_config
from tracker_lite.envs.safety import SafetyWrapper
from tracker_lite.hw.rig_env import open_rig_env


def main(port: str, steps: int) -> None:
    say = lambda *a: print(*a, flush=True)  # noqa: E731
    env = open_rig_env(port, make_config(), log=lambda m: say("log", m))
    kept = 0
    with SafetyWrapper(env, log=lambda m: say("log", m)) as safe:
        safe.reset()
        for k in range(steps):
            *_, truncated, info = safe.step([100.0, 20.0])
            if truncated:
                say("SAFE", info["safe_state"], info["safe_state_message"])
                break
            kept += 1
            say("step", k)
    say("kept", kept)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]))
