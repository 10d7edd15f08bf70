"""Guards on learning (fault-matrix rows M1, M2, M4): a bad update never reaches acting or a checkpoint.

`UpdateGuard.after(agent, metrics)` runs after every update. An update is bad when a metric
(losses, gradient norms, imagined values and returns) or a parameter is not finite, or when a
loss of `DIVERGE_KEYS` exceeds `DIVERGE_FACTOR` times the median of its last `HISTORY` good
values (after `WARMUP` good updates; a loss this far above its own history is a divergence, not
learning; the actor's loss is left out, it changes sign).
On a bad update the agent goes back to the last verified state (`keep`: at the start and after
every checkpoint that was written and read back), the event is counted in the metrics
(`guard/bad_updates`, `guard/rollbacks`) and said once with its reason. `PAUSE_AFTER` bad
updates among the last `PAUSE_WINDOW` (in a row, or alternating with good ones: a learning rate
1000 times too high diverges every other update after each rollback) pause learning (`paused`;
`LearnerCore.due` is then 0) with a message. Nothing
here raises or touches the rig: acting goes on with the last good policy the collector holds.

`finite_row(step)` is the replay's check of one row (M4): a row with a non-finite value is
dropped and counted by the writer, the rows around it are kept.
"""
from __future__ import annotations

import copy
import math
from collections import deque
from typing import Callable

import numpy as np

from ..nn.tree import flatten

DIVERGE_FACTOR = 1000.0
DIVERGE_KEYS = ("wm/loss", "critic/loss")
HISTORY = 50
WARMUP = 10
PAUSE_AFTER = 3
PAUSE_WINDOW = 10
_STATE = ("wm", "actor", "critic", "slow_critic", "actor_avg", "opt", "updates")


def finite_row(step: dict) -> bool:
    """True if every float value of a replay row is finite."""
    for v in step.values():
        a = np.asarray(v)
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            return False
    return True


def _bad_metric(metrics: dict) -> str | None:
    for k, v in metrics.items():
        if isinstance(v, (int, float, np.floating)) and not math.isfinite(float(v)):
            return f"{k} = {v}"
    return None


def _bad_param(agent) -> str | None:
    for name in ("wm", "actor", "critic"):
        for k, v in flatten(getattr(agent, name)).items():
            if not np.all(np.isfinite(v)):
                return f"parameter {name}/{k} is not finite"
    return None


class UpdateGuard:
    """See the module doc; `log` says what happened, once per event."""

    def __init__(self, log: Callable[[str], None]):
        self.log = log
        self.counts = {"bad_updates": 0, "rollbacks": 0}
        self.in_a_row = 0
        self._recent: deque = deque(maxlen=PAUSE_WINDOW)   # True for each bad update of the last PAUSE_WINDOW
        self.paused = False
        self._losses: dict[str, deque] = {}
        self._kept: dict | None = None

    def keep(self, agent) -> None:
        """Remember `agent`'s state as the last verified one (call after a verified checkpoint)."""
        self._kept = copy.deepcopy({k: getattr(agent, k) for k in _STATE})

    def _diverged(self, metrics: dict) -> str | None:
        for k, v in metrics.items():
            if k not in DIVERGE_KEYS:
                continue
            hist = self._losses.get(k)
            if hist is not None and len(hist) >= WARMUP:
                ref = float(np.median(np.abs(hist)))
                if abs(float(v)) > DIVERGE_FACTOR * max(ref, 1e-6):
                    return f"{k} = {float(v):.4g}, {DIVERGE_FACTOR:g} x above its median {ref:.4g}"
        return None

    def update(self, agent, train: Callable[[], dict]) -> dict:
        """Run one update (`train()`) and check it; `adam_update` refusing a non-finite gradient
        (FloatingPointError) is a bad update like any other."""
        try:
            metrics = train()
        except FloatingPointError as e:
            return self.after(agent, {}, why=str(e))
        return self.after(agent, metrics)

    def after(self, agent, metrics: dict, why: str | None = None) -> dict:
        """Check one finished update; on a bad one roll `agent` back. Returns the metrics with the counts."""
        why = why or _bad_metric(metrics) or _bad_param(agent) or self._diverged(metrics)
        self._recent.append(why is not None)
        if why is None:
            self.in_a_row = 0
            for k, v in metrics.items():
                if k in DIVERGE_KEYS:
                    self._losses.setdefault(k, deque(maxlen=HISTORY)).append(float(v))
            return {**metrics, **{f"guard/{k}": v for k, v in self.counts.items()}}
        self.counts["bad_updates"] += 1
        self.in_a_row += 1
        if self._kept is not None:
            for k, v in copy.deepcopy(self._kept).items():
                setattr(agent, k, v)
            self.counts["rollbacks"] += 1
            what = f"rolled back to the last verified state (update {agent.updates})"
        else:
            what = "no verified state to roll back to"
        self.log(f"learner: bad update ({why}): skipped, {what}; acting goes on with the last good policy")
        if sum(self._recent) >= PAUSE_AFTER and not self.paused:
            self.paused = True
            how = "in a row" if self.in_a_row >= PAUSE_AFTER else f"of the last {len(self._recent)}"
            self.log(f"learner: {sum(self._recent)} bad updates {how}: "
                     f"learning paused (check the learning rate and the replay); collection and the rig are not "
                     f"affected")
        clean = {k: v for k, v in metrics.items() if not (isinstance(v, float) and not math.isfinite(v))}
        return {**clean, **{f"guard/{k}": v for k, v in self.counts.items()}, "guard/paused": int(self.paused)}
