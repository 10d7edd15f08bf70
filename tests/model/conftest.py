"""Helpers for checking gradients through straight-through samples.

A straight-through sample z = onehot + p - sg(p) has the value of the one-hot but the
gradient of p. Its finite differences are zero almost everywhere, so to check the hand-written
backward we freeze the stop-gradient terms: the first forward records (onehot, p) of every
sampling call, and later forwards return onehot_rec + p(theta) - p_rec, whose true derivative is
exactly the straight-through gradient.
"""
from __future__ import annotations

import numpy as np
import pytest

from tracker_lite.nn import distributions as D


class FrozenST:
    def __init__(self) -> None:
        self.records: list[tuple[np.ndarray, np.ndarray]] = []
        self.kl_records: list[tuple[np.ndarray, np.ndarray]] = []
        self.replay = False
        self.i = 0
        self.j = 0
        self._orig = D.onehot_sample_forward
        self._orig_kl = D.kl_balanced_forward

    def kl(self, post, prior, balance=0.8, free_nats=1.0):
        """KL balancing with its stop-gradient operands frozen at the recorded forward."""
        if not self.replay:
            self.kl_records.append((post.copy(), prior.copy()))
            return self._orig_kl(post, prior, balance, free_nats)
        post0, prior0 = self.kl_records[self.j]
        self.j += 1
        a = D.categorical_kl_forward(post0, prior)[0].mean()     # KL(sg q || p): trains the prior
        b = D.categorical_kl_forward(post, prior0)[0].mean()     # KL(q || sg p): trains the posterior
        loss = balance * max(a, free_nats) + (1 - balance) * max(b, free_nats)
        return loss, a, None

    def __call__(self, logits, uniform, unimix=0.0):
        sample, probs, cache = self._orig(logits, uniform, unimix)
        if not self.replay:
            self.records.append((sample.copy(), probs.copy()))
            return sample, probs, cache
        onehot, p0 = self.records[self.i]
        self.i += 1
        return onehot + probs - p0, probs, cache

    def start_replay(self) -> None:
        self.replay = True
        self.rewind()

    def rewind(self) -> None:
        self.i = 0
        self.j = 0


@pytest.fixture
def frozen_st(monkeypatch):
    f = FrozenST()
    monkeypatch.setattr(D, "onehot_sample_forward", f)
    monkeypatch.setattr(D, "kl_balanced_forward", f.kl)
    return f
