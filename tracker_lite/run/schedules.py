"""Schedules as small predicate objects (DreamerV3 style) instead of modulo arithmetic in loops."""
from __future__ import annotations

import time


class Every:
    """True the first time `step` enters a new multiple of `every` (never if every <= 0)."""

    def __init__(self, every: int, start: int = 0) -> None:
        self.every = int(every)
        self._bucket = start // self.every if self.every > 0 else 0

    def __call__(self, step: int) -> bool:
        if self.every <= 0:
            return False
        bucket = step // self.every
        if bucket > self._bucket:
            self._bucket = bucket
            return True
        return False


class Clock:
    """True once every `seconds` of wall time (monotonic)."""

    def __init__(self, seconds: float) -> None:
        self.seconds, self._last = float(seconds), time.monotonic()

    def __call__(self) -> bool:
        now = time.monotonic()
        if now - self._last >= self.seconds:
            self._last = now
            return True
        return False


class Ratio:
    """How many updates are due so that updates / (steps - offset) tracks `ratio` (floor and cap).

    A resumed run counts from where it resumed (`start_steps`, `start_updates`), so a fine-tune may set
    another ratio than its base run's without the base run's steps making updates due at once. A fresh run
    (start_steps <= offset) counts from the end of prefill.
    """

    def __init__(self, ratio: float, offset: int = 0, start_steps: int = 0, start_updates: int = 0) -> None:
        self.ratio, self.offset = float(ratio), int(offset)
        self.start_steps, self.start_updates = max(int(start_steps), self.offset), int(start_updates)

    def target(self, steps: int) -> float:
        """Updates that should be done after `steps` env steps."""
        return self.start_updates + self.ratio * max(0, steps - self.start_steps)

    def due(self, steps: int, updates: int) -> int:
        """Updates to run now (>= 0) for `steps` env steps with `updates` done."""
        return max(0, int(self.target(steps)) - updates)

    def over_cap(self, steps: int, updates: int) -> bool:
        """True when the learner is ahead of the ratio (the async learner then waits)."""
        return updates >= self.target(steps)


def lr_scale(train_cfg, env_steps: int) -> float:
    """Learning-rate multiplier at `env_steps`: 1, then linear to lr_final_fraction over the last lr_decay_steps."""
    f, end, span = float(train_cfg.lr_final_fraction), int(train_cfg.steps), int(train_cfg.lr_decay_steps)
    start = max(0, end - span)
    if f >= 1.0 or env_steps <= start or end <= start:        # span <= 0 gives start == end: constant
        return 1.0
    progress = min(1.0, (env_steps - start) / (end - start))
    return 1.0 - (1.0 - f) * progress
