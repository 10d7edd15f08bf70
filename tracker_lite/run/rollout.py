"""`run_episode` and `EpisodeLog` by their long-standing import path; both live in driver.py."""
from .driver import EpisodeLog, run_episode

__all__ = ["EpisodeLog", "run_episode"]
