"""Where each Table II policy's tracking error comes from, beside the shipped PID in the same fitting.

    OPENBLAS_NUM_THREADS=1 python benchmarks/error_parts.py --out /tmp/t2_s1 --participants p1

For each participant's first training and fine-tunes in OUT/runs/table2-<p>/ (--match narrows the
fine-tunes by a glob), the run's deployed policy and then the shipped PID, each in the run's own
fitting, over --passes passes of the user's finger suite (the seeds `finetune` scores with, so the
policy's MSE is its finetune.json / first-eval figure). Per step, averaged over the suite:
- the MSE and its parts (tracker_lite.task.reward.error_parts): offset^2, the step-to-step "fast"
  part (the sensor's 0.5 deg white noise alone gives 0.25), the shares while the target is held and
  while it moves, and the mean error while held (signed, deg);
- the mean measured pressure of each muscle (kPa);
- for the policy, its world model's angle code: the decoded posterior angle - the measured angle, mean
  over the policy's steps (deg). The policy steers the angle its model believes to the target, so a
  fine-tune's bias here, beyond its first training's, shows up with the opposite sign in the held
  bias;
- the paper's reward, x 1000 per step, split into its tracking, effort and wrong-way terms
  (reward_parts): the learner maximises this, not the MSE, and it prices 200 kPa like a 1.6 deg error.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from tracker_lite.config import load_config                        # noqa: E402
from tracker_lite.model.agent import Agent                          # noqa: E402
from tracker_lite.run.wm_check import decoded_angle_deg           # noqa: E402
from tracker_lite.run.evaluate import evaluate_suite                # noqa: E402
from tracker_lite.run.policy import PolicyController                # noqa: E402
from tracker_lite.run.driver import training_trajectories      # noqa: E402
from tracker_lite.task.reward import error_parts, reward_parts     # noqa: E402
from tracker_lite.users.finetune import REPEAT_SEED_STRIDE, latest_checkpoint   # noqa: E402
from reward_check import runs_of, table_parser, use_table           # noqa: E402  (this folder: the same runs)


class CodeWatch(PolicyController):
    """The deployed policy, recording its world model's angle code (decoded - measured angle, deg) per step."""

    def __init__(self, agent: Agent, p_limit_kpa: float, codes: list) -> None:
        super().__init__(agent, p_limit_kpa)
        self.codes = codes

    def act(self, obs: np.ndarray, tau_raw: np.ndarray) -> np.ndarray:
        p = super().act(obs, tau_raw)
        feat = np.concatenate([self.carry["z"], self.carry["h"]], axis=-1)          # (1, feat): the posterior
        self.codes.append(float(decoded_angle_deg(self.agent, feat)[0, 0] - obs[0]))
        return p


def suite_logs(cfg, controller, passes: int) -> list:
    """Every episode of `passes` passes over the user's finger suite, scored the way finetune scores."""
    logs: list = []
    for k in range(passes):
        evaluate_suite(cfg, controller, "finger", seed=cfg.train.seed + REPEAT_SEED_STRIDE * k, logs=logs)
    return logs


def summarise(logs, task_cfg) -> dict:
    """Mean over episodes of error_parts, pressures and the reward's terms (steps 1 .. T-1, as the MSE).

    Tracking and effort are recomputed from the log (reward_parts); the wrong-way term is the logged
    reward's rest, since the log keeps the target's angle but not the trajectory's velocity column.
    """
    rows = []
    for g in logs:
        s = slice(1, g.n_steps)
        tvel = np.gradient(g.target_deg[:, 0], g.t_s)[s]           # (T-1,): held or moving
        r = dict(error_parts(g.angle_deg[s, 0], g.target_deg[s, 0], tvel))
        r.update({f"p{j + 1}": float(np.mean(g.pressure_kpa[s, j])) for j in range(g.pressure_kpa.shape[1])})
        terms = reward_parts(g.angle_deg[s], g.target_deg[s], g.velocity_dps[s], tvel[:, None], g.pressure_kpa[s],
                             task_cfg)
        r.update(track=terms["track"], effort=terms["effort"], reward=float(np.mean(g.reward[s])))
        r["wrong_way"] = r["reward"] - r["track"] - r["effort"]   # the log keeps the target angle, not its velocity
        rows.append(r)
    return {k: float(np.nanmean([r[k] for r in rows])) for k in rows[0]}


def row(label: str, s: dict, code: str = "") -> str:
    return (f"| {label} | {s['mse']:.2f} | {s['offset2']:.2f} | {s['fast']:.2f} | {s['held']:.2f} / {s['moving']:.2f} "
            f"| {s['held_bias']:+.2f} | {code} | {s['p1']:.0f} / {s['p2']:.0f} | {1e3 * s['track']:.2f} / {1e3 * s['effort']:.2f} "
            f"/ {1e3 * s['wrong_way']:.2f} = {1e3 * s['reward']:.2f} |")


def main() -> None:
    ap = table_parser(__doc__)
    ap.add_argument("--passes", type=int, default=3, help="passes over the suite per controller [3, as table2]")
    ap.add_argument("--no-pid", action="store_true", help="skip the PID rows")
    a = ap.parse_args()
    use_table(a.out)
    print("| run (its own fitting) | MSE | offset^2 | fast | held / moving | held bias [deg] | angle code [deg] "
          "| flexor / extensor [kPa] | reward x 1e3: track / effort / wrong way = total |")
    print("|---|---|---|---|---|---|---|---|---|")
    for p in a.participants:
        for run in runs_of(a.out, p, a.match):
            cfg = load_config(run / "config.json")
            agent = Agent(cfg, training_trajectories(cfg, cfg.train.seed), 1, 2, seed=cfg.train.seed)
            agent.restore(latest_checkpoint(run))          # as finetune's evaluate_checkpoint: the same draws
            codes: list = []
            policy = lambda c, run_dir=None, env=None: CodeWatch(agent, cfg.env.p_limit_kpa, codes)   # noqa: E731
            s = summarise(suite_logs(cfg, policy, a.passes), cfg.task)
            print(row(f"{p} {run.name}", s, f"{np.mean(codes):+.2f}"), flush=True)
            if not a.no_pid:
                print(row(f"{p} {run.name}: PID", summarise(suite_logs(cfg, "pid", a.passes), cfg.task)), flush=True)


if __name__ == "__main__":
    main()
