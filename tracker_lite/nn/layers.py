"""Dense, ELU, LayerNorm and MLP with hand-written backward passes.

Contract: `y, cache = *_forward(params, x)` and `dx, grads = *_backward(params, cache, dy)`,
`grads` keyed exactly like `params`. No state lives between calls. Inputs may have any
leading dims `(..., n)`; kernels work on 2-D views `(N, n)` so one `np.matmul` does the work.
The dtype follows the inputs: float32 parameters and inputs in the hot path, float64 in
gradient checks.

Caches hold references (not copies) to inputs and outputs: do not modify an array in place
between a forward call and its backward call.
"""
from __future__ import annotations

import numpy as np

# --------------------------------------------------------------------------- dense


def colsum(a: np.ndarray) -> np.ndarray:
    """Sum over the rows of a 2-D array, (N, n) -> (n,), as ones @ a.

    NumPy's reduction over the first axis pays per row: 70 us for 800 x 64 against 5 us for the
    matrix-vector product (the bias gradients of the batched heads, over B*T or starts*horizon rows).
    """
    return np.dot(_ones(a.shape[0], a.dtype), a)


_ONES: dict = {}


def _ones(n: int, dtype) -> np.ndarray:
    key = (n, np.dtype(dtype))
    if key not in _ONES:
        if len(_ONES) > 64:                       # a bounded cache: row counts repeat from update to update
            _ONES.clear()
        _ONES[key] = np.ones(n, dtype)
        _ONES[key].flags.writeable = False
    return _ONES[key]


def dense_init(rng: np.random.Generator, n_in: int, n_out: int, scale: float = 1.0) -> dict:
    """Glorot-uniform weights (n_in, n_out) times `scale`, zero bias (n_out,), float32."""
    if n_in < 1 or n_out < 1:
        raise ValueError(f"dense_init: n_in={n_in}, n_out={n_out}; both must be >= 1")
    limit = scale * np.sqrt(6.0 / (n_in + n_out))
    w = rng.uniform(-limit, limit, size=(n_in, n_out)).astype(np.float32)
    return {"w": w, "b": np.zeros(n_out, np.float32)}


def dense_forward(p: dict, x: np.ndarray) -> tuple[np.ndarray, tuple]:
    """y = x @ w + b over the last axis; x (..., n_in) -> y (..., n_out)."""
    w, b = p["w"], p["b"]
    n_in, n_out = w.shape
    if x.shape[-1] != n_in:
        raise ValueError(f"dense_forward: x has last dim {x.shape[-1]}, weights expect {n_in} (x {x.shape}, w {w.shape})")
    if x.ndim == 2:                               # the per-step case: no reshapes
        y = np.matmul(x, w)
        y += b
        return y, (x, None)
    lead = x.shape[:-1]
    x2 = x.reshape(-1, n_in)                      # (N, n_in), a view when x is contiguous
    y2 = np.matmul(x2, w)                         # (N, n_out)
    y2 += b
    return y2.reshape(*lead, n_out), (x2, lead)


def dense_backward(p: dict, cache: tuple, dy: np.ndarray, need_dx: bool = True,
                   need_grads: bool = True, sink: "GradSink | None" = None) -> tuple[np.ndarray | None, dict | None]:
    """dx = dy @ w.T, dw = x.T @ dy, db = sum(dy); `need_dx=False` skips dx (input is data),
    `need_grads=False` skips dw, db (frozen weights, e.g. the world model during imagination);
    with a `sink` the layer's (x, dy) go there and its grads are formed later, once for all steps."""
    x2, lead = cache
    w = p["w"]
    dy2 = dy if lead is None else dy.reshape(-1, w.shape[1])   # (N, n_out)
    grads = None
    if sink is not None:
        sink.dense(p, x2, dy2)
    elif need_grads:
        grads = {"w": np.matmul(x2.T, dy2), "b": colsum(dy2)}
    if not need_dx:
        return None, grads
    # (N, n_in): back through the weights, C-ordered, so the ELU backward that usually follows
    # runs over contiguous rows (the transposed view of w @ dy.T cost it up to 2x at 256 rows).
    # A one-output layer (value and reward heads) is an outer product: BLAS takes 3x longer for it
    # than a broadcast multiply over the (starts x horizon) rows.
    dx = np.multiply(dy2, w.T) if w.shape[1] == 1 else np.matmul(dy2, w.T)
    return (dx if lead is None or len(lead) == 1 else dx.reshape(*lead, w.shape[0])), grads


# --------------------------------------------------------------------------- ELU


def elu_forward(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """ELU(x) = x if x > 0 else exp(x) - 1; the cache is e = exp(min(x, 0)), which is ELU'(x).

    max(e - 1, x) is ELU because exp(x) - 1 >= x everywhere. np.exp is vectorised where np.expm1
    calls libm per element; the price is an absolute error of about 1 ulp of 1 (6e-8 in float32)
    just below zero, where expm1 would keep the relative precision. Keeping e makes the backward
    pass one multiply.
    """
    e = np.minimum(x, zeros_of(x))                # against an array: NumPy's minimum with a scalar is not vectorised
    np.exp(e, out=e)
    y = np.subtract(e, 1)
    np.maximum(y, x, out=y)                       # x on the positive side
    return y, e


def elu_backward(cache: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """ELU'(x) = 1 if x > 0 else exp(x), i.e. the cached exp(min(x, 0))."""
    return np.multiply(cache, dy)


_ZEROS: dict = {}


def zeros_of(x: np.ndarray) -> np.ndarray:
    """A read-only zero array of x's shape and dtype: views of one shared buffer per dtype, grown on demand."""
    buf = _ZEROS.get(x.dtype)
    if buf is None or buf.size < x.size:
        buf = np.zeros(max(x.size, 2 * (0 if buf is None else buf.size)), x.dtype)
        buf.flags.writeable = False
        _ZEROS[x.dtype] = buf
    return buf[:x.size].reshape(x.shape)


# --------------------------------------------------------------------------- LayerNorm


def layernorm_init(n: int) -> dict:
    """Gain g = 1 and offset b = 0 over the last axis of size n, float32."""
    return {"g": np.ones(n, np.float32), "b": np.zeros(n, np.float32)}


def layernorm_forward(p: dict, x: np.ndarray, eps: float = 1e-3) -> tuple[np.ndarray, tuple]:
    """y = g * (x - mean) / sqrt(var + eps) + b over the last axis (population variance).

    The means over the last axis are dot products with a (n,) vector of 1/n: one BLAS call each,
    where a reduction pays a loop set-up per row and einsum its parsing.
    """
    n = p["g"].shape[0]
    if x.shape[-1] != n:
        raise ValueError(f"layernorm_forward: x has last dim {x.shape[-1]}, params expect {n}")
    inv_n = _mean_vector(n, x.dtype)
    xc = x - np.dot(x, inv_n)[..., None]          # (..., n) centred
    s = np.dot(xc * xc, inv_n)[..., None]         # (..., 1) population variance
    s += eps
    np.sqrt(s, out=s)
    np.reciprocal(s, out=s)                       # inverse std
    xhat = xc
    xhat *= s                                     # reuse the centred buffer
    y = xhat * p["g"]
    y += p["b"]
    return y, (xhat, s)


def layernorm_backward(p: dict, cache: tuple, dy: np.ndarray, need_grads: bool = True,
                       sink: "GradSink | None" = None) -> tuple[np.ndarray, dict | None]:
    """dx = s * (dxhat - mean(dxhat) - xhat * mean(dxhat * xhat)), dxhat = g * dy; grads None if not
    needed or handed to a `sink` (see `dense_backward`)."""
    xhat, s = cache
    n = xhat.shape[-1]
    grads = None
    if sink is not None:
        sink.layernorm(p, xhat.reshape(-1, n), dy.reshape(-1, n))
    elif need_grads:
        dy2 = dy.reshape(-1, n)
        xh2 = xhat.reshape(-1, n)
        grads = {"g": colsum(dy2 * xh2), "b": colsum(dy2)}
    inv_n = _mean_vector(n, xhat.dtype)
    dxhat = dy * p["g"]                           # back through the gain
    m2 = np.dot(dxhat * xhat, inv_n)[..., None]   # (..., 1)
    dx = dxhat
    dx -= np.dot(dxhat, inv_n)[..., None]         # back through the mean subtraction
    m2 = xhat * m2
    dx -= m2                                      # back through the variance
    dx *= s
    return dx, grads


_MEANS: dict = {}


def _mean_vector(n: int, dtype) -> np.ndarray:
    """(n,) of 1/n: x @ it is the mean over the last axis."""
    key = (n, np.dtype(dtype))
    if key not in _MEANS:
        _MEANS[key] = np.full(n, 1.0 / n, dtype)
        _MEANS[key].flags.writeable = False
    return _MEANS[key]


# --------------------------------------------------------------------------- MLP


def mlp_init(rng: np.random.Generator, n_in: int, hidden: int, layers: int, n_out: int,
             out_scale: float = 1.0) -> dict:
    """`layers` x [Dense(hidden) -> ELU] then a linear Dense(n_out) under key "out"."""
    if layers < 0:
        raise ValueError(f"mlp_init: layers={layers} must be >= 0")
    p, n = {}, n_in
    for i in range(layers):
        p[f"l{i}"] = dense_init(rng, n, hidden)
        n = hidden
    p["out"] = dense_init(rng, n, n_out, scale=out_scale)
    return p


def _mlp_depth(p: dict) -> int:
    return len(p) - 1


def mlp_forward(p: dict, x: np.ndarray) -> tuple[np.ndarray, list]:
    """x (..., n_in) -> y (..., n_out) through the hidden Dense+ELU layers and the output layer."""
    caches = []
    h = x
    for i in range(_mlp_depth(p)):
        h, cd = dense_forward(p[f"l{i}"], h)
        h, ce = elu_forward(h)
        caches.append((cd, ce))
    y, cd = dense_forward(p["out"], h)
    caches.append(cd)
    return y, caches


def mlp_backward(p: dict, cache: list, dy: np.ndarray, need_dx: bool = True,
                 need_grads: bool = True, sink: "GradSink | None" = None) -> tuple[np.ndarray | None, dict | None]:
    """Back through output layer, then each ELU and Dense in reverse; grads keyed like p
    (None with `need_grads=False`, when only the input gradient is wanted, or with a `sink`)."""
    L = _mlp_depth(p)
    grads = {}
    need_grads = need_grads and sink is None
    dh, grads["out"] = dense_backward(p["out"], cache[L], dy, need_dx or L > 0, need_grads, sink)
    for i in range(L - 1, -1, -1):
        cd, ce = cache[i]
        dh = elu_backward(ce, dh)
        dh, grads[f"l{i}"] = dense_backward(p[f"l{i}"], cd, dh, need_dx or i > 0, need_grads, sink)
    return dh, ({k: grads[k] for k in p} if need_grads else None)   # same key order as params


# --------------------------------------------------------------------------- gradients over a loop


class GradSink:
    """Parameter gradients of layers applied at every step of a loop, formed once after the loop.

    A backward pass through T steps would form each step's dW = x_t.T @ dy_t and db = sum(dy_t)
    and add them up: 3 NumPy calls per layer per step. Handed a sink, the dense and LayerNorm
    backward passes only keep references to (x_t, dy_t); `grads(p)` then stacks them and forms
    the sum over all steps in one matmul and one reduction per leaf. Keyed by the parameter
    dicts' identity, so one sink serves every layer of a backward pass.
    """

    def __init__(self) -> None:
        self._pairs: dict[int, tuple[str, list, list]] = {}

    def _add(self, kind: str, p: dict, x: np.ndarray, dy: np.ndarray) -> None:
        entry = self._pairs.setdefault(id(p), (kind, [], []))
        entry[1].append(x)
        entry[2].append(dy)

    def dense(self, p: dict, x2: np.ndarray, dy2: np.ndarray) -> None:
        self._add("dense", p, x2, dy2)            # (N, n_in), (N, n_out)

    def layernorm(self, p: dict, xhat2: np.ndarray, dy2: np.ndarray) -> None:
        self._add("ln", p, xhat2, dy2)            # (N, n), (N, n)

    def grads(self, p: dict) -> dict:
        """Grads keyed like the parameter tree `p` (zeros for a layer that saw no step)."""
        entry = self._pairs.get(id(p))
        if entry is None:
            if all(isinstance(v, np.ndarray) for v in p.values()):
                return {k: np.zeros_like(v) for k, v in p.items()}
            return {k: self.grads(v) for k, v in p.items()}
        kind, xs, dys = entry
        x = xs[0] if len(xs) == 1 else np.concatenate(xs)       # (sum N, n_in)
        dy = dys[0] if len(dys) == 1 else np.concatenate(dys)   # (sum N, n_out)
        if kind == "dense":
            return {"w": np.matmul(x.T, dy), "b": colsum(dy)}
        return {"g": colsum(dy * x), "b": colsum(dy)}
