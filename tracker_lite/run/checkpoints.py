"""Checkpoints of a run: `checkpoints/ckpt-<env steps>.npz` (agent + optimisers) + `.json` (counters).

The last `keep` are kept. Restoring walks from the newest back and skips (and names) any file
that does not load, so a crash mid-write or a damaged file costs one checkpoint, never the run.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ..files import DamagedFileError, atomic_write_json, check_manifest, manifest_path
from ..model.agent import Agent


@dataclass
class Progress:
    """Counters of a run, saved with each checkpoint."""

    env_steps: int = 0
    episodes: int = 0
    last_eval_mse: float = float("nan")
    history: list = field(default_factory=list)


class Checkpoints:
    """`checkpoints/ckpt-<steps>.npz` + `.json` (progress), the last `keep` kept; load skips damaged ones."""

    def __init__(self, run_dir: Path, keep: int) -> None:
        self.dir, self.keep = Path(run_dir) / "checkpoints", keep

    def save(self, agent: Agent, progress: Progress) -> Path:
        self.dir.mkdir(parents=True, exist_ok=True)
        path = agent.save(self.dir / f"ckpt-{progress.env_steps:08d}.npz")
        atomic_write_json(path.with_suffix(".json"), {"env_steps": progress.env_steps, "episodes": progress.episodes,
                                                      "updates": agent.updates,
                                                      "last_eval_mse": None if np.isnan(progress.last_eval_mse) else progress.last_eval_mse})
        for old in sorted(self.dir.glob("ckpt-*.npz"))[:-self.keep]:
            old.unlink(missing_ok=True)
            old.with_suffix(".json").unlink(missing_ok=True)
            manifest_path(old).unlink(missing_ok=True)
        return path

    def restore_latest(self, agent: Agent, log: Callable[[str], None]) -> Progress | None:
        for path in sorted(self.dir.glob("ckpt-*.npz"), reverse=True):
            try:
                check_manifest(path, required=any(self.dir.glob("*.sha256")))   # a run that writes manifests
                agent.restore(path)
                meta = json.loads(path.with_suffix(".json").read_text())
            except (DamagedFileError, ValueError, OSError, KeyError) as e:
                log(f"skipping damaged checkpoint {path.name}: {e}")
                continue
            mse = meta.get("last_eval_mse")
            return Progress(int(meta["env_steps"]), int(meta["episodes"]), float("nan") if mse is None else mse)
        return None
