"""Parameter trees: nested dicts of arrays, flattened to "/"-joined keys for files and Adam.

A tree is a dict whose values are arrays or further dicts. Keys must be strings without "/".
Gradients are trees keyed exactly like the parameters they belong to.
"""
from __future__ import annotations

from typing import Any, Callable

import numpy as np

SEP = "/"


def flatten(tree: dict, prefix: str = "") -> dict[str, np.ndarray]:
    """Flatten a nested dict into {"a/b/c": array}, in insertion order."""
    out: dict[str, np.ndarray] = {}
    for k, v in tree.items():
        if not isinstance(k, str) or SEP in k or not k:
            raise ValueError(f"tree key {k!r} under {prefix!r}: keys must be non-empty strings without {SEP!r}")
        name = f"{prefix}{SEP}{k}" if prefix else k
        if isinstance(v, dict):
            out.update(flatten(v, name))
        else:
            out[name] = v
    return out


def unflatten(flat: dict[str, Any]) -> dict:
    """Inverse of `flatten`: {"a/b": x} -> {"a": {"b": x}}."""
    out: dict = {}
    for name, v in flat.items():
        parts = name.split(SEP)
        node = out
        for p in parts[:-1]:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ValueError(f"key {name!r}: {p!r} is both a leaf and a subtree")
        if parts[-1] in node:
            raise ValueError(f"key {name!r} appears twice")
        node[parts[-1]] = v
    return out


def tree_map(fn: Callable, *trees: dict) -> dict:
    """Apply `fn` leaf-wise over trees of identical structure; returns a new tree."""
    first = trees[0]
    for t in trees[1:]:
        if t.keys() != first.keys():
            raise ValueError(f"tree_map: key mismatch {sorted(first)} vs {sorted(t)}")
    out = {}
    for k, v in first.items():
        if isinstance(v, dict):
            out[k] = tree_map(fn, *(t[k] for t in trees))
        else:
            out[k] = fn(*(t[k] for t in trees))
    return out


def zeros_like(tree: dict) -> dict:
    """A tree of zero arrays with the shapes and dtypes of `tree`."""
    return tree_map(np.zeros_like, tree)


def tree_add_(acc: dict, tree: dict) -> dict:
    """In place: acc += tree, leaf by leaf (same keys required). Returns acc."""
    if acc.keys() != tree.keys():
        raise ValueError(f"tree_add_: key mismatch {sorted(acc)} vs {sorted(tree)}")
    for k, v in tree.items():
        if isinstance(v, dict):
            tree_add_(acc[k], v)
        else:
            acc[k] += v
    return acc


def tree_copy(tree: dict) -> dict:
    """A deep copy of the tree (arrays copied)."""
    return tree_map(np.array, tree)


def tree_astype(tree: dict, dtype) -> dict:
    """A copy of the tree with every leaf cast to `dtype` (e.g. float64 for gradient checks)."""
    return tree_map(lambda a: np.asarray(a, dtype=dtype).copy(), tree)


def tree_size(tree: dict) -> int:
    """Total number of scalars in the tree."""
    return int(sum(np.size(v) for v in flatten(tree).values()))
