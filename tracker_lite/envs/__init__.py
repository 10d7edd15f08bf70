"""The simulated finger rig: McKibben-muscle physics (`sim`), parameters (`params`), the env."""
from .finger_env import FingerEnv, make_env

__all__ = ["FingerEnv", "make_env"]
