"""`tracker-lite bench`: the figures the issues ask for, measured (never asserted in tests).

For a named preset: model sizes, median world-model update, actor-critic update and policy
step (observation in, pressures out), one simulator control step per preset, and the peak
resident memory of this process. The NumPy kernel timings are `python benchmarks/bench_nn.py`.
"""
from __future__ import annotations

import resource
import time

import numpy as np

from .config import Config, EnvConfig
from .control import build_pid
from .control.pid import PIDLaw
from .envs import make_env
from .model.agent import Agent, residual_starts
from .nn.tree import tree_size
from .run.budget import synthetic_batch
from .run.driver import training_trajectories


def _median_ms(fn, n: int) -> float:
    ts = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(ts))


def bench_model(cfg: Config, updates: int = 5, steps: int = 300) -> dict:
    """Sizes and median timings of the learner's parts for `cfg`, on synthetic replay data.

    A tracker+pid config is timed on the preset's shipped PID gains and imagines from the residual's
    own start states (warm, with the horizon inside the window), as its training does.
    """
    pid = None
    if cfg.ac.controller == "tracker+pid":
        pid = PIDLaw.make(build_pid(cfg).gains, 1, 2, cfg.env.p_limit_kpa, cfg.env.control_period_s)
    agent = Agent(cfg, training_trajectories(cfg, 0), seed=0, pid=pid)
    B, T, d = cfg.train.batch, cfg.train.seq_len, agent.d
    batch = synthetic_batch(cfg, d)
    pid_state, starts = residual_starts(pid, batch, cfg.ac.imagined_steps) if pid is not None else (None, None)
    post: list = []
    agent.train(batch)                                                   # warm-up
    wm_ms = _median_ms(lambda: post.append(agent.train_world_model(batch)[1]), updates)
    h, z, tau, ctx = post[-1]
    ac_ms = _median_ms(lambda: agent._train_actor_critic(h, z, tau, starts, ctx, pid_state), updates)
    carry = [agent.init_state(1)]
    obs, tau1 = batch["obs"][:1, 0], batch["tau"][:1, 0]

    def step():
        carry[0], _ = agent.act(carry[0], obs, tau1, explore=False)
    pol_ms = _median_ms(step, steps)
    return {"preset": cfg.preset, "params": {"world_model": tree_size(agent.wm), "actor": tree_size(agent.actor),
                                             "critic": tree_size(agent.critic)},
            "sizes": {"deter": d.deter, "stoch": f"{d.groups}x{d.classes}", "hidden": d.hidden, "layers": d.layers,
                      "ac_hidden": cfg.ac.hidden, "batch": B, "seq_len": T, "horizon": cfg.ac.imagined_steps,
                      "start_states": cfg.ac.start_states, "controller": cfg.ac.controller},
            "wm_update_ms": wm_ms, "ac_update_ms": ac_ms, "update_ms": wm_ms + ac_ms, "policy_step_ms": pol_ms}


def bench_step(preset: str, n_steps: int = 200) -> dict:
    """Median CPU time of one 100 ms simulator step on the nominal preset, and the x-real-time factor."""
    env = make_env(EnvConfig(preset=preset), seed=0)
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    acts = rng.uniform(0.0, env.p_limit_kpa, size=(n_steps, env.n_muscles))
    hold = np.repeat(acts[::5], 5, axis=0)[:n_steps]      # random pressures held 0.5 s
    times = []
    for a in hold:
        t0 = time.process_time_ns()
        env.step(a)
        times.append(time.process_time_ns() - t0)
    med = float(np.median(times)) / 1e6
    return {"preset": preset, "step_ms_median": med, "x_realtime": env.period_s * 1e3 / med,
            "dt_ms": env.params.dt * 1e3, "n_steps": n_steps}


def peak_rss_mb() -> float:
    """Peak resident set size of this process (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_bench(cfg: Config, updates: int = 5) -> dict:
    out = {"model": bench_model(cfg, updates=updates),
           "simulator": [bench_step(p) for p in ("manip", "finger")]}
    out["peak_rss_mb"] = peak_rss_mb()
    return out


def format_bench(res: dict) -> str:
    m = res["model"]
    lines = [f"preset {m['preset']}: params world model {m['params']['world_model']:,}, actor {m['params']['actor']:,}, "
             f"critic {m['params']['critic']:,}; sizes {m['sizes']}",
             f"  world-model update  {m['wm_update_ms']:8.1f} ms (median)",
             f"  actor-critic update {m['ac_update_ms']:8.1f} ms",
             f"  policy step         {m['policy_step_ms']:8.3f} ms (observation in, pressures out)"]
    for s in res["simulator"]:
        lines.append(f"  simulator {s['preset']:6s} step {s['step_ms_median']:.3f} ms CPU = {s['x_realtime']:.0f}x real time")
    lines.append(f"  peak memory {res['peak_rss_mb']:.0f} MB")
    return "\n".join(lines)
