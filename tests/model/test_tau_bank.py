"""TauBank draws whole windows of one training trajectory per row, from a random offset, held at the end."""
import numpy as np

from tracker_lite.config import make_config
from tracker_lite.model.tau_bank import TauBank
from tracker_lite.run.driver import training_trajectories
from tracker_lite.task.tau import normalise_tau, tau_windows


def test_rows_are_consecutive_windows_of_one_trajectory():
    cfg = make_config("debug")
    trs = training_trajectories(cfg, 0)[:3]
    bank = TauBank(trs, cfg)
    windows = [normalise_tau(tau_windows(tr, cfg.task.lookahead), cfg.task).astype(np.float32) for tr in trs]
    T = len(windows[0])
    for length in (16, T + 5):                                         # shorter than a trajectory, and longer
        out = bank.sample(np.random.default_rng(1), 40, length)
        assert out.shape == (40, length, bank.dim) and out.dtype == np.float32
        starts = set()
        for row in out:
            hits = [(j, s) for j, w in enumerate(windows) for s in range(max(1, len(w) - length + 1))
                    if np.array_equal(row, w[np.minimum(np.arange(s, s + length), len(w) - 1)])]
            assert hits, "a row is not a window of any training trajectory"
            starts.add(hits[0])
        assert len(starts) > (1 if length > T else 10)                # rows differ: random trajectory and offset
