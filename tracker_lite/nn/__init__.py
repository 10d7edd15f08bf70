"""NumPy neural-network core with hand-written, gradient-checked backward passes.

Modules: `tree` (parameter dicts), `layers` (dense, ELU, LayerNorm, MLP), `gru` (DreamerV2's
layer-normalised GRU step), `distributions` (straight-through categorical, balanced
KL, truncated-normal actor, Gaussian loss), `special` (float64 erfc / Phi / Phi^-1),
`adam`, `io` (atomic .npz save/load), `gradcheck`. Timings and the gradient-check report are
scripts in benchmarks/ (bench_nn.py, gradcheck_report.py).
Contract: `y, cache = forward(params, x)`, `dx, grads = backward(params, cache, dy)`.
"""
