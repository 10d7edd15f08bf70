"""DreamerV2's layer-normalised GRU cell and its backward pass, one step at a time.

Equations (dreamerv2.md section 1.3), x (B, n_in), h (B, S):
    q = [x ; h] @ W + b                      (B, 3S)   one dense layer, input first, state second
    p = LayerNorm(q)                         (B, 3S)   over all 3S jointly, eps 1e-3
    p_r, p_c, p_u = split(p, 3)              (B, S) each, in this order
    r = sigmoid(p_r); c = tanh(r * p_c); u = sigmoid(p_u - 1)
    h' = u * c + (1 - u) * h
The -1 update bias makes u ~ sigmoid(-1) ~ 0.27 at init, so the state is mostly copied.
Backward (section 9): g_c = u g; g_u = (c - h) g; g_h(direct) = (1 - u) g; g_pu = g_u u (1-u);
g_a = g_c (1 - c^2); g_pc = g_a r; g_pr = g_a p_c r (1 - r); then LayerNorm and dense backward.
"""
from __future__ import annotations

import numpy as np

from .layers import dense_forward, dense_backward, dense_init, layernorm_init, layernorm_forward, layernorm_backward

LN_EPS = 1e-3
UPDATE_BIAS = -1.0


def sigmoid(x: np.ndarray, shift=0.0) -> np.ndarray:
    """Logistic function of x + shift (a float or an array broadcasting against x), 1 / (1 + exp(-x - shift)),
    with the exponent capped at 80.

    One np.exp costs about half of np.tanh (the 0.5 (1 + tanh(x / 2)) form); the cap keeps
    float32's exp finite, and sigmoid(-80) ~ 2e-35 is zero for every use here.
    """
    e = np.subtract(-shift, x) if np.ndim(shift) == 0 else np.subtract(np.negative(shift), x)
    np.minimum(e, 80.0, out=e)
    np.exp(e, out=e)
    e += 1.0
    np.reciprocal(e, out=e)
    return e


def gru_init(rng: np.random.Generator, n_in: int, size: int) -> dict:
    """Dense [x; h] -> 3*size (Glorot, zero bias) and a LayerNorm over 3*size, float32."""
    return {"dense": dense_init(rng, n_in + size, 3 * size), "ln": layernorm_init(3 * size)}


def _check(p: dict, x: np.ndarray, h: np.ndarray, where: str) -> tuple[int, int]:
    n_all, s3 = p["dense"]["w"].shape
    S = s3 // 3
    n_in = n_all - S
    if h.shape[-1] != S or x.shape[-1] != n_in or x.shape[0] != h.shape[0]:
        raise ValueError(f"{where}: x {x.shape} and h {h.shape} do not fit the cell (n_in={n_in}, size={S}); "
                         f"expected x (B, [T,] {n_in}) and h (B, {S})")
    return n_in, S


_SHIFTS = {np.dtype(t): np.array([0.0, UPDATE_BIAS], t)[:, None] for t in (np.float32, np.float64)}
# (2, 1) per dtype: the reset gate unshifted, the update gate by -1


def _cell_forward(p: dict, q: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, tuple]:
    """From gate pre-activations q (B, 3S) and the old state h (B, S) to h' (B, S).

    The reset and update gates (the 1st and 3rd thirds of the LayerNorm output) go through one
    sigmoid as a strided (B, 2, S) view: at these sizes the number of NumPy calls is the cost.
    """
    B, S = h.shape
    pn, cl = layernorm_forward(p["ln"], q, LN_EPS)
    pn3 = pn.reshape(B, 3, S)
    ru = sigmoid(pn3[:, ::2], _SHIFTS[pn.dtype])   # (B, 2, S): r = sigmoid(p_r), u = sigmoid(p_u - 1)
    r, u = ru[:, 0], ru[:, 1]
    pc = pn3[:, 1]
    c = r * pc
    np.tanh(c, out=c)
    ch = c - h                                    # kept: the update gate's gradient is (c - h) dh'
    h_new = ch * u
    h_new += h                                    # h + u (c - h) = u c + (1 - u) h
    return h_new, (cl, ru, pc, c, ch)


def _cell_backward(p: dict, cache: tuple, dh_new: np.ndarray, need_grads: bool = True, sink=None
                   ) -> tuple[np.ndarray, np.ndarray, dict | None]:
    """Returns dq (B, 3S), the direct part of dh (B, S) and the LayerNorm grads (None if not needed)."""
    cl, ru, pc, c, ch = cache
    B, S = ch.shape
    r, u = ru[:, 0], ru[:, 1]
    dpre = np.empty((B, 3, S), dtype=np.result_type(dh_new, c))
    dc = u * dh_new                               # through u * c
    da = c * c
    np.subtract(1.0, da, out=da)
    da *= dc                                      # through tanh
    np.multiply(da, r, out=dpre[:, 1])            # through r * p_c, to p_c
    g = np.empty_like(ru)                         # (B, 2, S): d r, d u
    np.multiply(da, pc, out=g[:, 0])              # through r * p_c, to r
    np.multiply(ch, dh_new, out=g[:, 1])          # through u * (c - h)
    dsig = 1.0 - ru
    dsig *= ru                                    # sigmoid' = s (1 - s), both gates at once
    np.multiply(g, dsig, out=dpre[:, ::2])
    dq, gln = layernorm_backward(p["ln"], cl, dpre.reshape(B, 3 * S), need_grads, sink)
    dh_direct = dh_new - dc                       # (1 - u) * dh'
    return dq, dh_direct, gln


def gru_forward(p: dict, x: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, tuple]:
    """One step: x (B, n_in), h (B, S) -> h_new (B, S)."""
    n_in, _ = _check(p, x, h, "gru_forward")
    xh = np.concatenate([x, h], axis=1)           # (B, n_in + S)
    q, cd = dense_forward(p["dense"], xh)         # (B, 3S)
    h_new, cc = _cell_forward(p, q, h)
    return h_new, (cd, cc, n_in)


def gru_backward(p: dict, cache: tuple, dh_new: np.ndarray, need_grads: bool = True, sink=None
                 ) -> tuple[np.ndarray, np.ndarray, dict | None]:
    """One step back: dh_new (B, S) -> dx (B, n_in), dh (B, S), grads keyed like p (None if not needed,
    or handed to a `layers.GradSink` to be formed once over all steps)."""
    cd, cc, n_in = cache
    need_grads = need_grads and sink is None
    dq, dh, gln = _cell_backward(p, cc, dh_new, need_grads, sink)
    dxh, gd = dense_backward(p["dense"], cd, dq, need_grads=need_grads, sink=sink)  # (B, n_in + S)
    dh += dxh[:, n_in:]                           # through W_h
    return dxh[:, :n_in], dh, ({"dense": gd, "ln": gln} if need_grads else None)
