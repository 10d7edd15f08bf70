"""The PID on sticking joints: rig tuning over the emulator, its gains against the offline tune, and the velocity
feedforward's held-out check. Prints tables for docs/results.md; writes nothing into the repository.

  rig      for each participant, one at a time: the emulator behind a pty, `calibrate --port`, `tune-pid --port`
           (a tuning a safe state stopped goes on with `tune-pid --resume`, twice at most, in the same rig time);
           then `tune-pid --max-evals N` offline on the simulator (an evaluation budget, no wall clock: the
           denominator does not depend on the machine's load)
  compare  per participant: the calibrated band and zero offset, how tune-pid --port found its gains and the rig
           time it took, and the finger-suite MSE of the rig-tuned and the offline gains on the simulator, under
           the rig's safety supervisor (what the rig-tuned gains were tuned under) and bare (`eval --from-run`)
  rigsim   the rig procedure in-process on held-out participants, as a rig sees it (fresh noise every episode, a 1 s
           settle), in two arms: the search on the rig only, and with the plant fit (the fitted simulator's
           offline search, confirmed on the rig); the bare finger-suite MSE of each arm's gains over the offline
           tune's (OUT/off/X, made here if missing), per participant over --seeds
  diagnose where the rig-tuned gains lose to the offline ones (OUT/off/X, made by `rig` or `offline`): per
           participant the rigsim tune's bare suite MSE per trajectory against the offline gains', their ki / kp and
           kv, and both gains' mean MSE on the rig's own tuning trajectory over --runs rig-like runs (does the
           trajectory rank the offline gains lower, or does the search not reach them?)
  offline  only the offline tunes of `rig` (OUT/off/X)
  kv       the velocity feedforward at equal search budget: each participant's offline search without kv, then N
           more evaluations of the same search with kv among the keys or without; finger suite and typed set

  OPENBLAS_NUM_THREADS=1 nice -n 10 python benchmarks/friction_pid.py rig --out runs/friction
  python benchmarks/friction_pid.py compare --out runs/friction
  OPENBLAS_NUM_THREADS=1 nice -n 10 python benchmarks/friction_pid.py kv --out runs/kv --participants rfric31 rfric32
  OPENBLAS_NUM_THREADS=1 nice -n 10 python benchmarks/friction_pid.py rigsim --out runs/rigsim   # about 4 min a participant
  OPENBLAS_NUM_THREADS=1 nice -n 10 python benchmarks/friction_pid.py diagnose --out runs/friction   # about 5 min
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import tracker_lite.control.tune as tune
import tracker_lite.control.tune_rig as tune_rig
from tracker_lite.config import make_config
from tracker_lite.control.pid import PIDGains
from tracker_lite.envs import make_env
from tracker_lite.envs.range_gate import for_preset
from tracker_lite.envs.safety import SafetyWrapper
from tracker_lite.envs.tracking import TrackingEnv
from tracker_lite.files import atomic_write_json
from tracker_lite.run.driver import run_episode
from tracker_lite.run.evaluate import TYPED, evaluate_suite

FIGURE_SET = ["pf", "pf12"] + [f"rfric{i}" for i in range(1, 21)]
CLI = [sys.executable, "-c", "import sys; from tracker_lite.cli import main; sys.argv[0] = 'tracker-lite'; main()"]


def _run(args: list[str], log: Path, env: dict) -> int:
    with open(log, "w") as f:
        return subprocess.call(CLI + args, stdout=f, stderr=subprocess.STDOUT, env=env)


def rig(a) -> None:
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, TRACKER_LITE_RUNS=str(out / "runs"), TRACKER_LITE_CALIBRATION_DIR=str(out / "cal"))
    for p in a.participants:
        for attempt in (1, 2, 3):
            if a.what == "offline":
                break
            if (out / f"ok-{p}").exists():
                break
            link = out / f"pty-{p}"
            link.unlink(missing_ok=True)
            emu = subprocess.Popen(CLI + ["emulate", "--preset", "finger", "--participant", p, "--speed", str(a.speed),
                                          "--link", str(link)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                   env=env)
            for _ in range(100):
                if link.exists():
                    break
                time.sleep(0.2)
            t0 = time.monotonic()
            crc = 0
            if not (out / f"cal-ok-{p}").exists():
                crc = _run(["calibrate", "--user", f"u{p}", "--port", str(link), "--yes", "--max-kpa", "300"],
                           out / f"cal-{p}-{attempt}.log", env)
                if crc == 0:
                    (out / f"cal-ok-{p}").touch()
            trc = None
            if crc == 0:                 # a tuning a safe state stopped goes on (--resume) after the acknowledge
                rec = out / "runs" / f"u{p}" / "pid_gains.json"
                again = rec.is_file() and not json.loads(rec.read_text()).get("complete", True)
                trc = _run(["tune-pid", "--preset", "finger", "--user", f"u{p}", "--port", str(link), "--minutes",
                            str(a.minutes)] + (["--resume"] if again else []), out / f"tune-{p}-{attempt}.log", env)
            emu.terminate()
            emu.wait()
            with open(out / "summary.log", "a") as f:
                f.write(f"{p} attempt {attempt} calibrate rc {crc} tune rc {trc} wall {time.monotonic() - t0:.0f} s\n")
            if crc == 0 and trc == 0:
                (out / f"ok-{p}").touch()
        if a.offline and not (out / "off" / p / "pid_gains.json").is_file():
            _run(["tune-pid", "--preset", "finger", "--set", f"env.participant={p}", "--max-evals", str(a.max_evals),
                  "--run-dir", str(out / "off" / p)], out / f"off-{p}.log", env)


def supervised(cfg):
    """The simulator under the rig's safety supervisor (limit, rate limit, ROM gate), as a rig runs."""
    return SafetyWrapper(make_env(cfg.env, 0), gate=for_preset(cfg.env.preset), log=lambda m: None)


def compare(a) -> None:
    out = Path(a.out)
    print("| participant | band (deg) | zero offset (deg) | method (relay tries) | rig s | rig-tuned | offline | ratio | "
          "bare: rig-tuned / offline |")
    print("|---|---|---|---|---|---|---|---|---|")
    ratios, bare = [], []
    for p in a.participants:
        rig_d, off_d, cal = out / "runs" / f"u{p}", out / "off" / p, out / "cal" / f"u{p}.json"
        if not all(x.is_file() for x in (rig_d / "pid_gains.json", off_d / "pid_gains.json", cal)):
            print(f"| {p} | missing |")
            continue
        rec, prof = (json.loads(x.read_text()) for x in (rig_d / "pid_gains.json", cal))
        cfg = make_config("finger", {"env.participant": p})
        ev = lambda d, e=None: evaluate_suite(cfg, "pid", "finger", seed=0, controller_run_dir=d, env=e)["mean"]  # noqa: E731
        m_rig, m_off = ev(rig_d, supervised(cfg)), ev(off_d, supervised(cfg))
        b_rig, b_off = ev(rig_d), ev(off_d)
        fmt = lambda x: "safe state" if x is None else f"{x:.2f}"                       # noqa: E731
        r = m_rig / m_off if m_rig is not None and m_off is not None else None
        if r is not None:
            ratios.append(r)
        bare.append(b_rig / b_off)
        lo, hi = prof["rest_band_deg"]
        method = ("relay" if rec["method"] == "relay" else "step-FOPDT-SIMC") + {
            tune_rig.PLANT_FIT: ", plant fit", "rig search": ", rig search"}.get(rec.get("search"), "")
        again = f", resumed {rec['resumed']}x" if rec.get("resumed") else ""
        print(f"| {p} | {hi - lo:.1f} | {prof['zero_offset_deg']:+.2f} | {method} ({len(rec.get('relay_tries') or [])}{again}) | "
              f"{rec.get('rig_s_used', 0):.0f}{'' if rec.get('complete', True) else ' (stopped)'} | {fmt(m_rig)} | "
              f"{fmt(m_off)} | {'-' if r is None else f'{r:.2f}'} | {b_rig:.2f} / {b_off:.2f} = {b_rig / b_off:.2f} |",
              flush=True)
    ratios, bare = np.array(ratios), np.array(bare)
    print(f"\nsupervised: {np.sum(ratios <= 1.2)} of {len(ratios)} within 1.2x (median {np.median(ratios):.2f}); "
          f"bare: {np.sum(bare <= 1.2)} of {len(bare)} (median {np.median(bare):.2f})")


class RigLike:
    """A simulator env as a rig behaves: every reset draws fresh noise (a rig has no seed), 1 s vented settle."""

    settle_s = 1.0

    def __init__(self, env):
        self.env = env

    def __getattr__(self, name: str):
        if name == "env":
            raise AttributeError(name)
        return getattr(self.env, name)

    def reset(self, seed=None, options=None):
        return self.env.reset(seed=None, options=options)

    def step(self, action):
        return self.env.step(action)


RIGSIM_ARMS = {"rig search": False, "plant fit": True}      # tune_relay(plant_fit=...)


def offline_tune(cfg, d: Path, max_evals: int) -> Path:
    """`tune-pid --set env.participant=X --max-evals N` in-process (the same call): OUT/off/X, made once."""
    if not (d / "pid_gains.json").is_file():
        rec = tune.tune_pid(cfg, lambda: make_env(cfg.env, 0), run_episode, budget_s=float("inf"),
                            log=lambda s: None, max_evals=max_evals)
        atomic_write_json(d / "pid_gains.json", dict(rec, tuned_on="simulator"))
    return d


def rigsim(a) -> None:
    """Per held-out participant: the offline tune, then the rig procedure in-process without and with the plant fit;
    the bare finger-suite MSE of each arm's gains over the offline gains'."""
    arms = {arm: RIGSIM_ARMS[arm] for arm in a.arms}
    ratios = {arm: [] for arm in arms}
    for p in a.participants:
        cfg = make_config("finger", {"env.participant": p})
        suite = lambda d: evaluate_suite(cfg, "pid", "finger", seed=0, controller_run_dir=d)["mean"]  # noqa: E731
        m_off = suite(offline_tune(cfg, Path(a.out) / "off" / p, a.max_evals))
        row = [f"offline {m_off:.2f}"]
        for arm, fit in arms.items():
            vals = []
            for seed in a.seeds:
                d = Path(a.out) / arm.replace(" ", "_") / f"{p}-s{seed}"
                if not (d / "pid_gains.json").is_file():
                    env = SafetyWrapper(RigLike(make_env(cfg.env, seed)), gate=for_preset(cfg.env.preset),
                                        log=lambda m: None)
                    try:
                        rec = tune_rig.tune_relay(cfg, env, run_episode, rig_s=60.0 * a.minutes, log=lambda s: None,
                                                  max_evals=a.max_evals, plant_fit=fit)
                    except tune.TuningStopped as e:          # the experiments left the range: no gains to compare
                        print(f"{p} seed {seed}: {arm}: stopped ({e})", flush=True)
                        continue
                    atomic_write_json(d / "pid_gains.json", rec)
                rec = json.loads((d / "pid_gains.json").read_text())
                vals.append(suite(d))
                ratios[arm].append(vals[-1] / m_off)
                if fit:
                    pf = rec.get("plant_fit", {})
                    runs = lambda k: np.mean([np.inf if x is None else x for x in pf.get(k) or [np.nan]])  # noqa: E731
                    row.append(f"[s{seed}: fit {pf.get('fit', {}).get('mse_deg2', float('nan')):.2f} deg^2, rig "
                               f"{runs('incumbent_runs'):.2f} vs fit {runs('candidate_runs'):.2f}, kept {rec.get('search')}]")
            row.append(f"{arm} {np.mean(vals):.2f} ({np.mean(vals) / m_off:.2f}x)")
        print(f"{p}: " + ", ".join(row), flush=True)
    for arm, r in ratios.items():
        r = np.array(r)
        print(f"{arm}: ratio to offline median {np.median(r):.2f}, mean {r.mean():.2f}, within 1.2x {np.sum(r <= 1.2)} "
              f"of {len(r)}")


def rig_like_tune(cfg, p: str, seed: int, minutes: float, out: Path) -> Path | None:
    """The rig procedure in-process as a rig sees it (RigLike under the supervisor); its run folder, None if it stopped."""
    d = out / f"{p}-s{seed}"
    if not (d / "pid_gains.json").is_file():
        env = SafetyWrapper(RigLike(make_env(cfg.env, seed)), gate=for_preset(cfg.env.preset), log=lambda m: None)
        try:
            rec = tune_rig.tune_relay(cfg, env, run_episode, rig_s=60.0 * minutes, log=lambda s: None)
        except (tune.TuningStopped, RuntimeError) as e:
            print(f"{p} seed {seed}: {e}", flush=True)
            return None
        atomic_write_json(d / "pid_gains.json", rec)
    return d


def tuning_traj_mse(cfg, gains: PIDGains, runs: int) -> float:
    """Mean MSE of `gains` on the rig's tuning trajectory over `runs` rig-like runs (fresh noise each)."""
    env = SafetyWrapper(RigLike(make_env(cfg.env, 7)), gate=for_preset(cfg.env.preset), log=lambda m: None)
    lo, hi = env.angle_range_deg
    tracking, traj = TrackingEnv(env, cfg.task), tune_rig.rig_tuning_trajectory(lo, hi)
    vals = []
    for _ in range(runs):
        try:
            vals.append(tune.mean_mse(tracking, gains, [traj], cfg.env.p_limit_kpa, run_episode,
                                      bounds=(lo - tune_rig.GUARD_MARGIN_DEG, hi + tune_rig.GUARD_MARGIN_DEG)))
        except tune.TuningStopped:
            env.acknowledge()
    return float(np.mean(vals)) if vals else float("nan")


def diagnose(a) -> None:
    out = Path(a.out)
    ratios, lower_on_traj, per = [], 0, {}
    for p in a.participants:
        off = out / "off" / p
        if not (off / "pid_gains.json").is_file():
            print(f"{p}: no offline tune in {off} (run `offline` first)")
            continue
        cfg = make_config("finger", {"env.participant": p})
        suite = lambda d: {r["name"]: r["mse"] for r in evaluate_suite(cfg, "pid", "finger", seed=0,  # noqa: E731
                                                                        controller_run_dir=d)["trajectories"]}
        g_off = PIDGains.from_dict(json.loads((off / "pid_gains.json").read_text())["gains"])
        s_off = suite(off)
        dirs = [d for d in (rig_like_tune(cfg, p, s, a.minutes, out / f"rigsim-{a.minutes:g}min") for s in a.seeds) if d]
        if not dirs:
            continue
        gs = [PIDGains.from_dict(json.loads((d / "pid_gains.json").read_text())["gains"]) for d in dirs]
        s_rig = [suite(d) for d in dirs]
        r = [np.mean(list(s.values())) / np.mean(list(s_off.values())) for s in s_rig]
        ratios += r
        for k in s_off:
            per.setdefault(k, []).append(np.mean([s[k] for s in s_rig]) / s_off[k])
        t_off, t_rig = tuning_traj_mse(cfg, g_off, a.runs), np.mean([tuning_traj_mse(cfg, g, a.runs) for g in gs])
        lower_on_traj += int(t_off < t_rig)
        print(f"{p}: suite ratio {' '.join(f'{x:.2f}' for x in r)} | per trajectory rig / offline "
              + " ".join(f"{k} {np.mean([s[k] for s in s_rig]):.2f}/{s_off[k]:.2f}" for k in s_off)
              + f" | ki/kp {' '.join(f'{g.ki / g.kp:.1f}' for g in gs)} / {g_off.ki / g_off.kp:.1f}, kv/kff "
              + " ".join(f"{g.kv / max(g.kff, 1e-9):.2f}" for g in gs) + f" / {g_off.kv / max(g_off.kff, 1e-9):.2f}"
              + f" | tuning trajectory (mean of {a.runs}) rig {t_rig:.2f}, offline {t_off:.2f}", flush=True)
    ratios = np.array(ratios)
    print(f"\n{len(ratios)} tunes at {a.minutes:g} min: suite ratio median {np.median(ratios):.2f}, mean {ratios.mean():.2f}, "
          f"within 1.2x {np.sum(ratios <= 1.2)}; per trajectory (median over participants) "
          + ", ".join(f"{k} {np.median(v):.2f}" for k, v in per.items())
          + f"; the offline gains score lower on the rig's tuning trajectory for {lower_on_traj} participants")


def kv(a) -> None:
    full = tuple(tune.SEARCH_KEYS)
    arms = (("without kv", tuple(k for k in full if k != "kv")), ("with kv", full))
    tot = {name: [] for name, _ in arms}
    for p in a.participants:
        cfg = make_config("finger", {"env.participant": p})
        base = Path(a.out) / p / "base" / "pid_gains.json"
        if not base.is_file():
            tune.SEARCH_KEYS = arms[0][1]
            rec = tune.tune_pid(cfg, lambda: make_env(cfg.env, 0), run_episode, budget_s=1e9, log=lambda s: None,
                                max_evals=a.base_evals)
            atomic_write_json(base, rec)
        rec = json.loads(base.read_text())
        lo, hi = cfg.task.angle_min_deg, cfg.task.angle_max_deg
        for name, keys in arms:
            d = Path(a.out) / p / name.replace(" ", "_")
            if not (d / "pid_gains.json").is_file():
                tune.SEARCH_KEYS = keys
                g, ref = tune.refine(TrackingEnv(make_env(cfg.env, 0), cfg.task), PIDGains.from_dict(rec["gains"]),
                                     tune.tuning_set("finger", lo, hi), cfg.env.p_limit_kpa, run_episode, 1e9,
                                     max_evals=a.extra_evals)
                atomic_write_json(d / "pid_gains.json", dict(rec, gains=g.to_dict(), refine=ref))
            g = json.loads((d / "pid_gains.json").read_text())["gains"]
            s = evaluate_suite(cfg, "pid", "finger", seed=0, controller_run_dir=d)["mean"]
            t = evaluate_suite(cfg, "pid", TYPED, seed=0, controller_run_dir=d)
            tot[name].append((s, t["mean"]))
            print(f"{p} {name}: kv {g.get('kv', 0.0):.3f}; suite {s:.2f}, typed {t['mean']:.2f} "
                  + " ".join(f"{k} {v:.2f}" for k, v in t["types"].items()), flush=True)
    for name, v in tot.items():
        v = np.array(v)
        print(f"{name}: mean suite {v[:, 0].mean():.2f}, mean typed {v[:, 1].mean():.2f} over {len(v)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=["rig", "offline", "compare", "kv", "rigsim", "diagnose"])
    ap.add_argument("--out", required=True, help="folder of the runs (made by rig / kv, read by compare)")
    ap.add_argument("--participants", nargs="+", default=None,
                    help="default: pf pf12 rfric1..rfric20 (rig, compare); rfric31..rfric36 (kv); rfric21..28 (rigsim)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2], help="rigsim: noise seeds of each tuning")
    ap.add_argument("--arms", nargs="+", choices=list(RIGSIM_ARMS), default=list(RIGSIM_ARMS),
                    help="rigsim: which arms to run")
    ap.add_argument("--speed", type=float, default=2.0, help="rig: the emulator's speed (device time / wall time)")
    ap.add_argument("--minutes", type=float, default=5.0, help="rig: tune-pid --minutes; diagnose: rig time")
    ap.add_argument("--runs", type=int, default=6, help="diagnose: rig-like runs of each gains on the tuning trajectory")
    ap.add_argument("--no-offline", dest="offline", action="store_false",
                    help="rig: only the rig runs (the offline tunes in OUT/off/ come from another run)")
    ap.add_argument("--max-evals", type=int, default=400,
                    help="offline tunes (and rigsim's searches): evaluations, with no wall-clock budget")
    ap.add_argument("--base-evals", type=int, default=60, help="kv: evaluations of the search without kv")
    ap.add_argument("--extra-evals", type=int, default=40, help="kv: more evaluations, with kv or without")
    a = ap.parse_args()
    if a.participants is None:
        a.participants = ([f"rfric{i}" for i in range(31, 37)] if a.what == "kv" else
                          [f"rfric{i}" for i in range(21, 29)] if a.what == "rigsim" else FIGURE_SET)
    {"rig": rig, "offline": rig, "compare": compare, "kv": kv, "rigsim": rigsim, "diagnose": diagnose}[a.what](a)


if __name__ == "__main__":
    main()
