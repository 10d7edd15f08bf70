"""Today's learner against an older commit, side by side: world-model update, actor-critic update, policy step.

    OPENBLAS_NUM_THREADS=1 python benchmarks/speed.py [--old 9ae33cf] [--rounds 5] [--sizes default,large]

The old commit is unpacked with `git archive` into a temporary folder; the new side is this working
tree (uncommitted edits included) unless --new names a commit. Each side runs in its own Python
process (so neither sees the other's modules or allocator state), both built with the same seed and
fed the same synthetic replay batch. The processes take turns, A B A B ..., one measurement block
each per round, and the figures are per-round medians: the machine is shared, so the ratio of two
blocks measured seconds apart is the figure to read, not either absolute time.

Speed-up = old / new (above 1: today's learner is faster). Sizes: `default` is the default preset;
`large` is deter 128, 16x16 latents, 2x128 MLPs, 256 imagination starts. At the default size it also
prints the Pi budget: the updates per env step a Pi 4 core (about 1/7 of this x86 core) and a Pi 5
core (about 1/4) sustain at 10 Hz, from this run's update times and from 9ae33cf's quiet-core
figure scaled by this run's speed-up.
"""
from __future__ import annotations

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")              # before numpy is imported: one BLAS thread

import argparse  # noqa: E402
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
PARTS = ("wm", "ac", "total", "policy")
LABELS = {"wm": "WM update", "ac": "AC update", "total": "WM + AC", "policy": "policy step"}
SIZES = {
    "default": {},
    "large": {"model.deter": 128, "model.stoch_groups": 16, "model.stoch_classes": 16, "model.hidden": 128,
              "ac.hidden": 128, "ac.start_states": 256},
}


# ----------------------------------------------------------------------------- worker (one per side and size)

def synthetic_batch(cfg, d, seed: int = 0) -> dict:
    """A replay batch in raw units (B, T, ...), the same for both sides.

    Written here rather than imported from tracker_lite.run.budget: the older commit measured has no
    such module, and both sides must time the same batch."""
    import numpy as np
    B, T = cfg.train.batch, cfg.train.seq_len
    rng = np.random.default_rng(seed)
    return {"obs": (rng.normal(size=(B, T, d.obs)) * [20, 100, 80, 80] + [0, 0, 150, 150]).astype(np.float32),
            "action": rng.uniform(-1, 1, (B, T, d.act)).astype(np.float32),
            "reward": (-rng.random((B, T)) * 0.1).astype(np.float32),
            "target": np.zeros((B, T, 2), np.float32),
            "tau": (rng.normal(size=(B, T, d.tau)) * 20).astype(np.float32),
            "tau_prev": (rng.normal(size=(B, T, d.tau)) * 20).astype(np.float32),
            "is_first": np.zeros((B, T), bool), "is_last": np.zeros((B, T), bool)}


def build(size: str):
    """(world-model step, actor-critic step, policy step) callables on a seeded agent."""
    from tracker_lite.config import make_config
    from tracker_lite.model.agent import Agent
    try:
        from tracker_lite.run.driver import training_trajectories
    except ImportError:                           # commits before the one episode driver
        from tracker_lite.run.train_loop import training_trajectories
    cfg = make_config("default", SIZES[size])
    agent = Agent(cfg, training_trajectories(cfg, 0), seed=0)
    batch = synthetic_batch(cfg, agent.d)
    post = [agent.train_world_model(batch)[1]]

    def wm():
        post[0] = agent.train_world_model(batch)[1]

    def ac():
        h, z, tau, ctx = post[0]
        agent._train_actor_critic(h, z, tau, None, ctx)

    carry = [agent.init_state(1)]
    obs, tau1 = batch["obs"][:1, 0], batch["tau"][:1, 0]

    def policy():
        carry[0], _ = agent.act(carry[0], obs, tau1, explore=False)
    wm(), ac(), policy()                          # warm-up: first-call costs (erfc fit, page faults)
    return wm, ac, policy


def worker(src: str, size: str) -> None:
    """Serve measurement blocks: each stdin line `updates steps` -> one JSON line of per-part medians (ms)."""
    sys.path.insert(0, src)
    import resource
    import statistics
    import tracker_lite
    where = Path(tracker_lite.__file__).resolve()
    if not str(where).startswith(str(Path(src).resolve())):
        raise SystemExit(f"speed.py worker: imported tracker_lite from {where}, not from {src}")
    wm, ac, policy = build(size)
    print(json.dumps({"ready": str(where.parent)}), flush=True)
    for line in sys.stdin:
        updates, steps = (int(v) for v in line.split())
        t = {"wm": [], "ac": [], "policy": []}
        for _ in range(updates):
            for name, fn in (("wm", wm), ("ac", ac)):
                t0 = time.perf_counter()
                fn()
                t[name].append(time.perf_counter() - t0)
        for _ in range(steps):
            t0 = time.perf_counter()
            policy()
            t["policy"].append(time.perf_counter() - t0)
        out = {k: 1e3 * statistics.median(v) for k, v in t.items()}
        out["total"] = out["wm"] + out["ac"]
        out["rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        print(json.dumps(out), flush=True)


# ----------------------------------------------------------------------------- driver

def unpack(rev: str, into: Path) -> Path:
    """`git archive rev` of this repository, extracted under `into`; returns the source root."""
    try:
        sha = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--verify", f"{rev}^{{commit}}"],
                             check=True, capture_output=True, text=True).stdout.strip()
    except subprocess.CalledProcessError as e:
        raise SystemExit(f"speed.py: {rev!r} is not a commit of {REPO} ({e.stderr.strip()}); "
                         f"give --old/--new a hash, branch or tag") from None
    root = into / sha[:12]
    root.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(REPO), "archive", sha, "tracker_lite"], check=True,
                             capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(root)], input=archive, check=True)
    return root


class Side:
    """One side's worker process."""

    def __init__(self, name: str, src: Path, size: str) -> None:
        self.name, self.rounds = name, []
        self.proc = subprocess.Popen([sys.executable, __file__, "--worker", str(src), "--size", size],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, cwd=str(src),
                                     env={**os.environ, "PYTHONPATH": str(src)})
        self.where = self._read()["ready"]

    def _read(self) -> dict:
        line = self.proc.stdout.readline()
        if not line:
            raise SystemExit(f"speed.py: the {self.name} worker exited (code {self.proc.wait()}); see its error above")
        return json.loads(line)

    def block(self, updates: int, steps: int) -> None:
        self.proc.stdin.write(f"{updates} {steps}\n")
        self.proc.stdin.flush()
        self.rounds.append(self._read())

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def _med(xs: list[float]) -> float:
    xs = sorted(xs)
    n = len(xs)
    return xs[n // 2] if n % 2 else 0.5 * (xs[n // 2 - 1] + xs[n // 2])


def _fmt(v: float) -> str:
    return f"{v:.3f}" if v < 10 else f"{v:.1f}"


def report(size: str, old: Side, new: Side) -> list[str]:
    lines = [f"size {size}: {len(old.rounds)} rounds, old then new in each; ms per call, median [min - max] over rounds",
             f"  {'part':<12}{'old':>28}{'new':>28}   speed-up old/new (per round: median [min - max])"]
    for part in PARTS:
        a = [r[part] for r in old.rounds]
        b = [r[part] for r in new.rounds]
        ratios = [x / y for x, y in zip(a, b)]
        cell = lambda xs: f"{_fmt(_med(xs))} [{_fmt(min(xs))} - {_fmt(max(xs))}]"
        lines.append(f"  {LABELS[part]:<12}{cell(a):>28}{cell(b):>28}   "
                     f"{_med(ratios):.2f}x [{min(ratios):.2f} - {max(ratios):.2f}]")
    lines.append(f"  peak RSS of the worker: old {old.rounds[-1]['rss_mb']:.0f} MB, new {new.rounds[-1]['rss_mb']:.0f} MB")
    return lines


PI_CORES = {"Pi 4": 1 / 7, "Pi 5": 1 / 4}        # = tracker_lite.run.budget.PI_CORE_SPEED (a worker may run an older tree)
QUIET_9AE33CF_MS = 20.1 + 68.6                    # 9ae33cf's default update on a quiet core (docs/results.md)


def pi_budget(old: Side, new: Side, old_label: str, rate_hz: float = 10.0, ratio: float = 0.5) -> list[str]:
    """Updates per env step a Pi core sustains at `rate_hz` with the default preset, old and new; the
    quiet-core lines scale 9ae33cf's documented time, so they are printed only against that commit."""
    a = _med([r["total"] for r in old.rounds])
    b = _med([r["total"] for r in new.rounds])
    rows = [(f"{old_label}, this run", a), ("today, this run", b)]
    if old_label.startswith("9ae33cf"):
        rows += [("9ae33cf, quiet core (docs)", QUIET_9AE33CF_MS),
                 ("today, quiet core (scaled)", QUIET_9AE33CF_MS * b / a)]   # scaled by this run's ratio
    lines = [f"Pi budget at {rate_hz:g} Hz, default preset (the recipe asks for {ratio:g} updates per step):",
             f"  {'':<34}{'update ms':>10}" + "".join(f"{k + ' upd/step':>16}" for k in PI_CORES)]
    for label, ms in rows:
        lines.append(f"  {label:<34}{ms:>10.1f}" + "".join(f"{1e3 / ms * c / rate_hz:>16.2f}" for c in PI_CORES.values()))
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--old", default="9ae33cf", help="commit to compare against [9ae33cf]")
    ap.add_argument("--new", default=None, help="commit for the new side [this working tree]")
    ap.add_argument("--rounds", type=int, default=5, help="A B rounds (>= 5 for a figure) [5]")
    ap.add_argument("--updates", type=int, default=3, help="WM and AC updates per block [3]")
    ap.add_argument("--steps", type=int, default=300, help="policy steps per block [300]")
    ap.add_argument("--sizes", default="default,large", help="comma list of: " + ", ".join(SIZES))
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--size", default="default", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        return worker(args.worker, args.size)
    sizes = [s for s in args.sizes.split(",") if s]
    bad = [s for s in sizes if s not in SIZES]
    if bad or args.rounds < 1 or args.updates < 1 or args.steps < 1:
        raise SystemExit(f"speed.py: sizes must be among {', '.join(SIZES)} (got {bad}); rounds, updates and steps >= 1")
    with tempfile.TemporaryDirectory(prefix="speed-") as tmp:
        old_src = unpack(args.old, Path(tmp))
        new_src = REPO if args.new is None else unpack(args.new, Path(tmp))
        print(f"old: {args.old} ({old_src}); new: {args.new or 'working tree'} ({new_src}); "
              f"OPENBLAS_NUM_THREADS={os.environ['OPENBLAS_NUM_THREADS']}; {args.updates} updates and "
              f"{args.steps} policy steps per block", flush=True)
        for size in sizes:
            old, new = Side("old", old_src, size), Side("new", new_src, size)
            try:
                for _ in range(args.rounds):
                    old.block(args.updates, args.steps)
                    new.block(args.updates, args.steps)
            finally:
                old.close()
                new.close()
            print("\n".join(report(size, old, new)), flush=True)
            if size == "default":
                print("\n".join(pi_budget(old, new, args.old)), flush=True)


if __name__ == "__main__":
    main()
