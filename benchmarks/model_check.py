"""What each world model of a Table II folder gets right: open-loop error and the response to the action.

    OPENBLAS_NUM_THREADS=1 python benchmarks/model_check.py --out /tmp/t2_steady_s1 --participants p1

For each participant's first training and fine-tunes in OUT/runs/table2-<p>/ (--match narrows the
fine-tunes by a glob), in the run's own fitting:
- the open-loop angle RMSE of the model's prior at 1, 5 and 20 steps, on episodes the run's own
  policy drives (acting noise on; tracker_lite.run.wm_check.model_rollouts);
- the action response (`action_response` below): hold the action, or the action
  with one muscle raised by --delta, for --hold steps, in the simulator and in the model, and compare
  the angle changes. "slope" is the least-squares slope of the model's change on the simulator's
  (1: right on average), "err" the RMSE of their difference relative to the simulator's RMS.
After the first fine-tune of each re-fitting, the row "first model here" is the first training's
model and policy in that fitting: how far the re-fitting moved the plant from what the base run learnt.
"""
from __future__ import annotations

import copy
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tracker_lite.config import load_config                  # noqa: E402
from tracker_lite.envs.spaces import action_to_kpa, kpa_to_action   # noqa: E402
from tracker_lite.envs.tracking import TrackingEnv          # noqa: E402
from tracker_lite.hw import factory                          # noqa: E402
from tracker_lite.model import world_model as WM             # noqa: E402
from tracker_lite.run.driver import training_trajectories    # noqa: E402
from tracker_lite.run.policy import PolicyController         # noqa: E402
from tracker_lite.run.wm_check import model_rollouts, policy_episodes, rmse_at, windows   # noqa: E402
from tracker_lite.run.policy import policy_from_run          # noqa: E402
from reward_check import runs_of, table_parser, use_table    # noqa: E402  (this folder: the same runs)

HORIZONS = (1, 5, 20)


def action_response(agent, cfg, episodes: int = 4, hold: int = 3, delta: float = 0.3, every: int = 7,
                    seed: int = 77) -> dict:
    """The model's and the simulator's angle change (deg) after `hold` steps of a_t + delta e_j against a_t.

    The run's policy (acting noise on) drives `episodes` training-target episodes of the simulator in
    `cfg`'s fitting. Every `every` steps (after 10) each muscle j in turn gets `delta` (action units; taken
    off instead where it would pass 1); both branches start from deep copies of the env, so they share
    its noise draws, and from the same posterior state in the model (prior mode, open loop). Returns
    per muscle: sim and model (N,) arrays of the change per unit sign of the perturbation, the
    least-squares slope of model on sim, and the RMSE of model - sim relative to the sim's RMS.
    """
    if hold < 1 or delta <= 0 or delta >= 2:
        raise ValueError(f"action_response: hold {hold} must be >= 1 and delta {delta} in (0, 2)")
    rng = np.random.default_rng(seed)
    trajs = training_trajectories(cfg, seed + 1000)
    tracking = TrackingEnv(factory.make_env_for(cfg, seed=seed), cfg.task)
    lim, m = cfg.env.p_limit_kpa, agent.d.act
    sim, model = [], []                                                          # (N, m) each
    for _ in range(episodes):
        obs, info = tracking.reset(seed=int(rng.integers(2**31)),
                                   options={"trajectory": trajs[int(rng.integers(len(trajs)))]})
        ctrl = PolicyController(agent, lim, explore=True)
        for t in range(cfg.env.episode_steps - hold - 1):
            a_kpa = ctrl.act(obs, info["tau"])
            if t >= 10 and t % every == 0:
                a0 = kpa_to_action(a_kpa, lim)                                   # (m,)
                held = np.repeat(a0[None], m + 1, axis=0)                        # row 0: a_t; row 1 + j: muscle j moved
                for j in range(m):
                    held[1 + j, j] += delta if a0[j] + delta <= 1.0 else -delta
                sign = np.sign(np.diagonal(held[1:]) - a0)                       # (m,)
                ends = []
                for a in held:
                    branch = copy.deepcopy(tracking)
                    for _ in range(hold):
                        o = branch.step(action_to_kpa(a, lim))[0]
                    ends.append(float(o[0]))
                sim.append(sign * (np.asarray(ends[1:]) - ends[0]))
                acts = np.repeat(held[:, None], hold, axis=1).astype(np.float32)  # (m + 1, hold, m)
                h, z = (np.repeat(ctrl.carry[k], m + 1, 0) for k in ("h", "z"))
                pred = WM.open_loop(agent.wm, agent.d, h, z, acts)[:, -1, 0] * cfg.task.angle_scale_deg   # (m + 1,)
                model.append(sign * (pred[1:] - pred[0]))
            obs, _, _, truncated, info = tracking.step(a_kpa)
            if truncated:
                break
    s, mo = np.asarray(sim), np.asarray(model)                                  # (N, m)
    out = {"points": int(s.shape[0]), "hold": hold, "delta": delta, "muscles": []}
    for j in range(m):
        sj, mj = s[:, j], mo[:, j]
        out["muscles"].append({"sim": sj, "model": mj, "slope": float((mj * sj).sum() / max((sj * sj).sum(), 1e-12)),
                               "rel_error": float(np.sqrt(np.mean((mj - sj) ** 2)) / max(np.sqrt(np.mean(sj ** 2)), 1e-12))})
    return out


def check(run: Path, env_of: Path | None, a) -> str:
    """One table row's figures: open-loop RMSE at HORIZONS, then slope / err per muscle."""
    agent, cfg = policy_from_run(run, None if env_of is None else load_config(env_of / "config.json"))
    eps = policy_episodes(agent, cfg, a.steps, a.seed)
    wins = windows(eps, 10, max(HORIZONS), 5)
    rm = rmse_at(model_rollouts(agent, eps, wins, 10, max(HORIZONS)), eps, wins, horizons=HORIZONS)
    resp = action_response(agent, cfg, episodes=a.episodes, hold=a.hold, delta=a.delta, seed=a.seed + 1)
    cells = [f"{rm[k]:.2f}" for k in HORIZONS]
    cells += [f"{mu['slope']:.2f} / {mu['rel_error']:.2f} ({mu['sim'].mean():+.1f} deg)" for mu in resp["muscles"]]
    return " | ".join(cells)


def main() -> None:
    ap = table_parser(__doc__)
    ap.add_argument("--steps", type=int, default=2000, help="policy-driven env steps for the open-loop check")
    ap.add_argument("--episodes", type=int, default=4, help="episodes of the action-response check")
    ap.add_argument("--hold", type=int, default=3, help="steps the (perturbed) action is held")
    ap.add_argument("--delta", type=float, default=0.3, help="perturbation in action units (0.3 = 15 %% of the limit)")
    ap.add_argument("--seed", type=int, default=4321)
    a = ap.parse_args()
    use_table(a.out)
    print(f"| run | open-loop RMSE [deg] at {' / '.join(map(str, HORIZONS))} steps | flexor: slope / err (sim change) "
          f"| extensor: slope / err (sim change) |")
    print("|---|---|---|---|")
    for p in a.participants:
        runs = runs_of(a.out, p, a.match)
        base = next((r for r in runs if r.name.startswith("train-")), None)
        fittings_done = set()
        for run in runs:
            print(f"| {p} {run.name} | {check(run, None, a)} |", flush=True)
            fitting = run.name.split("-")[1]                                  # finetune-r<R>-...: re-fitting R
            if run.name.startswith("finetune-") and base is not None and fitting not in fittings_done:
                fittings_done.add(fitting)                                    # once per re-fitting
                print(f"| {p} first model here ({fitting}) | {check(base, run, a)} |", flush=True)


if __name__ == "__main__":
    main()
