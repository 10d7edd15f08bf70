"""Fine-tuning's fitting: which fitting (glove placement) each sequence comes from, and the checkpoint widening.

A fine-tune after the glove was re-fitted trains one model on this fitting's data and the earlier
fittings' (the base run's replay). The replay marks every batch row: `this_fitting` (B,) bool.
- finetune.this_fitting_share: how much of each batch comes from this fitting (run/replay.py);
- finetune.start_in_this_fitting: imagination starts only from this fitting's states (`start_mask`);
- finetune.fitting_input: the transition gets a 0/1 input c, 1 on this fitting's sequences and when
  acting (a policy always acts in its own run's fitting), 0 on an earlier fitting's (`fitting_input`);
- finetune.fitting_gain: also c * a_{t-1}, this fitting's own action weights (the world model's
  `Dims.gated_action`).
The rows of W_in that c (and c * a) feed start at zero on every fine-tune (`widen_fitting_input`),
so the fine-tune starts from exactly the base run's model, for c = 0 or 1.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import Config
from ..nn.io import load_params, save_params
from .world_model import Dims


def fitting_input(d: Dims, this_fitting: np.ndarray | None, batch: int) -> np.ndarray | None:
    """c (B, 1): 1 on rows of this fitting (None: every row), 0 on an earlier one's; None without the input."""
    if not d.fitting:
        return None
    rows = np.ones(batch, bool) if this_fitting is None else np.asarray(this_fitting, bool)   # (B,)
    return rows.astype(np.float32)[:, None]


def start_mask(cfg: Config, this_fitting: np.ndarray | None, n_rows: int) -> np.ndarray | None:
    """(B*T,) imagination starts allowed by finetune.start_in_this_fitting, or None (all rows).

    A batch with no row of this fitting (or only such rows) starts from every row, never from none.
    """
    if not cfg.finetune.start_in_this_fitting or this_fitting is None:
        return None
    rows = np.asarray(this_fitting, bool)                                # (B,)
    if not rows.any() or rows.all():
        return None
    return np.repeat(rows, n_rows // rows.shape[0])                      # (B*T,), rows are B-major


def widen_fitting_input(path: Path, d: Dims) -> None:
    """Give a checkpoint a fitting input whose weights are zero, in place, atomically.

    The base run's transition weights W_in (stoch + act [+ 1 [+ act]], hidden) get zero rows for c
    (and for c * a with a gated action), or have theirs zeroed when the base had them: c now marks
    this new fitting. Their Adam moments are zero too.
    """
    if not d.fitting:
        raise ValueError("widen_fitting_input: the model has no fitting input; set finetune.fitting_input")
    params, opt, extra = load_params(path)
    trees = [params["wm"]] + ([] if opt is None else [opt["m"]["wm"], opt["v"]["wm"]])
    n_in, n_all = d.stoch + d.act, d.n_in
    for tree in trees:
        w = tree["img_in"]["w"]                                            # (n_in [+ 1 [+ act]], hidden)
        if w.shape[1] != d.hidden or not n_in <= w.shape[0] <= n_in + 1 + d.act:
            raise ValueError(f"{path}: wm/img_in/w has shape {w.shape}; this model needs ({n_in}[+1[+{d.act}]], "
                             f"{d.hidden}) (a checkpoint of another model size)")
        w = w[:n_all]                                                      # a gated base, fine-tuned without the gate
        w = np.concatenate([w, np.zeros((n_all - w.shape[0], d.hidden), w.dtype)], axis=0)
        w[n_in:] = 0.0
        tree["img_in"]["w"] = w
    save_params(path, params, opt_state=opt, extra=extra)
