"""The paper's Table II on the finger simulator: first training, after re-attachment, after fine-tuning.

    OPENBLAS_NUM_THREADS=1 python benchmarks/table2.py --out runs/table2 \\
        --train-steps 36000 --finetune-steps 9000 --seed 0 --reattach auto --jobs 3

For each simulated participant (p1, p2, p3) it runs the product's own workflow, one CLI process
per stage, each stage's output kept in OUT (a finished stage is reused, so an interrupted table
can be completed):
  1. `tracker-lite calibrate --user table2-<p> --participant <p> --yes`   -> OUT/calibration/
  2. `tracker-lite train --user table2-<p> --preset finger --steps N1`     -> OUT/runs/table2-<p>/train-N1/
     ("after first training": its final checkpoint on the user's finger suite, scored in-process the
      way finetune scores its two: a freshly restored agent, so the same checkpoint scores the same)
  3. `tracker-lite finetune --user table2-<p> --reattach R --steps N2`     -> OUT/runs/table2-<p>/finetune-r<R>-N2-x3-<knobs>/
     ("after re-attachment": the base policy in the new fitting, after the zero-offset re-measure;
      "after fine-tuning": the same evaluation after N2 more env steps)
  4. in-process, for reference: the base policy in the new fitting with the calibration's zero
     offset, i.e. what re-attachment costs when the zero offset is not re-measured; and the shipped
     PID on both fittings (what the re-fitting does to the task itself).
  5. in-process, the baseline a lab would use: the PID tuned for the participant in the first fitting
     (tune-pid's procedure on the user's range and limit), scored there against the first training;
     in the re-fitting the same gains left untouched, and the PID re-tuned for the re-fitting, both
     against the fine-tuned policy. Headline: Tracker / tuned PID per participant, +/- its standard
     error (benchmarks/ratio.py: a paired bootstrap over the suite's trajectories; each trajectory's
     MSE is already the mean of its passes).
Each cell is the finger suite's MSE (deg^2) mean +/- std over its four trajectories (ddof 0), each
trajectory's MSE the mean of --eval-repeats passes (default 3).
The paper's budgets are N1 <= 36,000 steps (60 min) and N2 <= 9,000 steps (15 min); smaller
budgets and the small presets make a smoke run: `--preset finger+tiny --finetune-preset finetune+tiny`
(mechanics only, seconds) or `finger+debug` / `finetune+debug` (a small model that learns, minutes).
Run folders are named by their budgets (and fine-tune folders by their passes and knob values:
the fine-tune preset's, then --finetune-set), so a run with other settings never reuses them. The table, the
seeds, the commands and the check "fine-tuning below the re-attached
MSE and within 10 % of the first" go to stdout and OUT/table2.md (and OUT/table2.json).

`--first-only` stops after stage 2 and reports each participant's first training against the PID tuned
for it (to OUT/table2-first.md and .json); with `--unseen` it is issue 26's plants nobody tuned for:

    OPENBLAS_NUM_THREADS=1 python benchmarks/table2.py --out runs/unseen --unseen --first-only --train-steps 36000

`--pid-only` trains nothing: it calibrates, chooses the re-fitting as the pipeline does, builds the first
fitting's config as `train --user` does and the re-fitting's as `finetune --reattach` does (its zero-offset
re-measure included, the profile left unwritten), and scores stage 5's three PID cells per participant
(OUT/table2-pid.md and .json); the gains are cached where the pipeline looks for them:

    OPENBLAS_NUM_THREADS=1 python benchmarks/table2.py --pid-only --out runs/table2-pid --seed 0 --reattach auto

Re-attachment seed: one mount draw (muscle_sim.md section 6) for every participant. `--reattach auto`
(the default) calibrates everyone first and takes the first seed from 1 up whose re-fitting keeps the
task feasible: re-zeroed the way `finetune` does, the shipped PID must score within 25 % of its
first-fitting MSE for every participant (`pick_reattach`; the scores of every seed tried go to
OUT/reattach-auto.json). Seed 1 fails it: at p2's 300 kPa limit the re-fitted flexor saturates below
the suite's 35-37 deg plateaus (PID 2.9 -> 8.6 deg^2), so no controller could come back within 10 %;
seed 2 shrinks every reach; seed 3 passes (zero offsets move by +3.9 to +4.9 deg). The table also
prints the shipped PID on both fittings, so a reader sees what the re-fitting does to the task itself.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


KNOB_TAGS = {"finetune.this_fitting_share": "rf", "ac.actor_ema": "ema", "train.lr_final_fraction": "lrf",
             "model.lr": "wmlr", "ac.actor_lr": "alr", "ac.critic_lr": "clr", "finetune.start_in_this_fitting": "sr",
             "train.train_ratio": "tr", "finetune.fitting_input": "fi", "finetune.fitting_gain": "fg"}


def atomic_write_text(path: Path, text: str) -> None:
    """Caches and tables are written atomically, so an interrupted table never leaves a torn file to reuse."""
    from tracker_lite.files import atomic_write_text as write
    write(path, text)


def finetune_knobs(a) -> dict:
    """The fine-tune knobs this table sets: the fine-tune preset's, then --finetune-set."""
    from tracker_lite.config import config_value, make_config, parse_set, with_overrides
    from tracker_lite.users.finetune import check_knobs, preset_knobs
    knobs = preset_knobs(a.finetune_preset)
    knobs.update(check_knobs(parse_set(a.finetune_sets)))
    typed = with_overrides(make_config("default"), knobs)            # "true" -> True, "0.5" -> 0.5
    return {k: float(config_value(typed, k)) for k in knobs}


def finetune_dir(a, runs: Path, reattach: int) -> Path:
    """The fine-tune run's folder, named by its seed, budget, evaluation passes (x1 is left unnamed) and the
    values of its knobs, so a table with other knobs (a changed preset included) never reuses it."""
    from tracker_lite.config import RENAMED_KEYS
    knobs = finetune_knobs(a)
    earlier = {new: old for old, new in RENAMED_KEYS.items()}       # ordered by RENAMED_KEYS' first names, the
    order = sorted(knobs, key=lambda k: earlier.get(k, k))            # order existing table folders are named in
    tag = "".join(f"-{KNOB_TAGS.get(k, re.sub(r'[^A-Za-z0-9]+', '_', k))}{float(knobs[k]):g}" for k in order)
    return runs / f"finetune-r{reattach}-{a.finetune_steps}{_x(a.eval_repeats)}{tag}"


def _x(passes: int) -> str:
    """The folder or cache suffix of a number of evaluation passes (none for one)."""
    return f"-x{passes}" if passes != 1 else ""


def score_repeats(a) -> int:
    """Passes over the suite per cell of the table: --score-repeats, else the fine-tune stage's own."""
    return a.score_repeats if a.score_repeats is not None else a.eval_repeats


def stage_commands(p: str, a, reattach: int) -> list[tuple[str, Path, list[str]]]:
    """(stage, marker file that says it is done, command) for one participant."""
    user = f"table2-{p}"
    runs = Path(a.out) / "runs" / user
    cli = [sys.executable, "-m", "tracker_lite.cli"]
    sets = [x for s in a.sets for x in ("--set", s)]
    cal = cli + ["calibrate", "--user", user, "--participant", p, "--yes", "--seed", str(a.seed)]
    if a.max_kpa is not None:
        cal += ["--max-kpa", str(a.max_kpa)]
    base, new = runs / f"train-{a.train_steps}", finetune_dir(a, runs, reattach)
    train = cli + ["train", "--user", user, "--preset", a.preset, "--steps", str(a.train_steps),
                   "--seed", str(a.seed), "--run-dir", str(base), "--reattach", "-1"] + sets   # the first fitting
    if interrupted_training(base):             # a killed first training goes on from its last checkpoint
        train = cli + ["train", "--run-dir", str(base), "--resume"]
    ft = cli + ["finetune", "--user", user, "--preset", a.finetune_preset, "--steps", str(a.finetune_steps),
                "--reattach", str(reattach), "--base", str(base), "--run-dir", str(new),
                "--eval-repeats", str(a.eval_repeats)] + [x for k in a.finetune_sets for x in ("--set", k)]
    if a.limit_steps is not None:
        ft += ["--limit-steps", str(a.limit_steps)]
    return [("calibrate", Path(a.out) / "calibration" / f"{user}.json", cal),
            ("train", runs / f"train-{a.train_steps}" / "summary.json", train),
            ("finetune", new / "finetune.json", ft)]


# the gains a user's `tune-pid --user` leaves in runs/NAME/pid_gains.json, put there by a stage of its own (its stamp
# says it ran; the gains file itself exists before, so it cannot be the marker)
INSTALL_GAINS = ("import os, shutil, sys; from pathlib import Path; src, dst, stamp = sys.argv[1:4]; "
                 "shutil.copyfile(src, dst + '.tmp'); os.replace(dst + '.tmp', dst); Path(stamp).write_text(src)")


def is_residual(a) -> bool:
    """The first training is the residual controller (`--set ac.controller=tracker+pid`)."""
    from tracker_lite.config import make_config, parse_set
    return make_config(a.preset, parse_set(a.sets)).ac.controller == "tracker+pid"


def with_tuned_bases(a, p: str, r: int, stages: list) -> list:
    """The residual's stages: the user's PID tuned for the first fitting before the first training, re-tuned for
    the re-fitting before the fine-tune, as a user runs `tune-pid --user` each time; the gains are the tuned PID
    cells' own (tuned_pid_cells' cache), so the residual learns on the very PID it is measured against."""
    from tracker_lite.control import GAINS_FILE
    runs = Path(a.out) / "runs" / f"table2-{p}"
    install = lambda src, stamp: (f"tune-pid ({stamp})", runs / f"pid-installed-{stamp}.txt",   # noqa: E731
                                  [sys.executable, "-c", INSTALL_GAINS, str(src / GAINS_FILE), str(runs / GAINS_FILE),
                                   str(runs / f"pid-installed-{stamp}.txt")])
    first_cfg = first_fitting_config(a, p)
    out = [stages[0], install(_tuned_gains(first_cfg, runs / "pid-first", a.pid_budget_s), "first"), stages[1]]
    if len(stages) > 2:                              # a fine-tune follows (not with --first-only)
        refit_cfg, _ = refit_config(a, p, r, first_cfg)
        out += [install(_tuned_gains(refit_cfg, runs / f"pid-refit-r{r}", a.pid_budget_s), f"r{r}"), stages[2]]
    return out


def check_first_fitting(out: Path, participants, train_steps: int, trained_ok: bool = True) -> None:
    """Refuse a first training on a profile a fine-tune has re-zeroed: its offset is another fitting's.

    A profile copied into a new table folder after its fine-tunes carries a re-fitting's offset, off by up to
    4.2 deg in the first fitting (docs/results.md, Table II). `train --reattach -1` refuses a profile that records
    its fitting; this check also catches one that does not, by the re-zero in its history.
    """
    for p in participants:
        user = f"table2-{p}"
        prof, done = out / "calibration" / f"{user}.json", out / "runs" / user / f"train-{train_steps}" / "summary.json"
        if (trained_ok and done.is_file()) or not prof.is_file():
            continue
        events = [h.get("event") for h in json.loads(prof.read_text(encoding="utf-8")).get("history", [])]
        if "finetune re-zero" in events:
            raise SystemExit(f"table2: {prof} was re-zeroed by a fine-tune, so its zero offset belongs to a re-fitting, "
                             f"not to the first fitting that {user}'s first training needs; delete it (table2 "
                             f"calibrates afresh) or use a new --out")


def interrupted_training(run: Path) -> bool:
    """A first training that was stopped: a config and a checkpoint, but no summary.json."""
    return (run / "config.json").is_file() and not (run / "summary.json").is_file() and \
        any((run / "checkpoints").glob("ckpt-*.json"))


def clear_interrupted_finetune(new: Path) -> bool:
    """Remove a fine-tune folder left without finetune.json (a stopped stage), so the stage can run again.

    `finetune` refuses a non-empty folder; this one is the table's own output, and its replay files are
    hard links to (or copies of) the base run's, which stays untouched.
    """
    import shutil
    if new.is_dir() and not (new / "finetune.json").is_file() and any(new.iterdir()):
        print(f"table2: {new} was left by a stopped fine-tune (no finetune.json): removing it to run it again",
              file=sys.stderr, flush=True)
        shutil.rmtree(new)
        return True
    return False


def run_chains(chains: dict[str, list], parallel: int, env: dict) -> dict[str, float]:
    """Run each participant's stages in order, `parallel` participants at a time; wall seconds per stage."""
    pending = {p: list(stages) for p, stages in chains.items()}
    running: dict[str, tuple] = {}
    walls: dict[str, float] = {}
    failed = []
    while pending or running:
        for p in list(pending):
            if len(running) >= parallel or p in running:
                continue
            stages = pending[p]
            while stages and stages[0][1].is_file():
                print(f"{p}: {stages[0][0]} done before, reused ({stages[0][1]})", file=sys.stderr, flush=True)
                stages.pop(0)
            if not stages:
                del pending[p]
                continue
            name, marker, cmd = stages.pop(0)
            if name == "finetune":
                clear_interrupted_finetune(marker.parent)
            log_path = Path(env["TRACKER_LITE_RUNS"]).parent / "logs" / f"{p}-{marker.parent.name}.log"   # one per run
            log_path.parent.mkdir(parents=True, exist_ok=True)
            log = open(log_path, "w")
            print(f"{p}: start {name}: {shlex.join(cmd)}", file=sys.stderr, flush=True)
            running[p] = (subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env), name, log, log_path,
                          time.monotonic())
        time.sleep(0.2)
        for p, (proc, name, log, log_path, t0) in list(running.items()):
            if proc.poll() is None:
                continue
            log.close()
            del running[p]
            walls[f"{p}/{name}"] = time.monotonic() - t0
            if proc.returncode != 0:
                failed.append(f"{p} {name} (exit {proc.returncode}; see {log_path})")
                pending.pop(p, None)
            print(f"{p}: {name} {'done' if proc.returncode == 0 else 'FAILED'} in {walls[f'{p}/{name}']:.0f} s",
                  file=sys.stderr, flush=True)
    if failed:
        raise SystemExit("table2: stages failed: " + "; ".join(failed))
    return walls


def _cell(r: dict) -> str:
    return f"{r['mean']:.1f} +/- {r['std']:.1f}"


def not_rezeroed(a, runs: Path, r: int) -> dict:
    """The first policy in the re-attached fitting with the calibration's zero offset (no re-measure); cached."""
    path = runs / f"not-rezeroed-r{r}-{a.train_steps}{_x(score_repeats(a))}.json"
    if path.is_file():
        return json.loads(path.read_text())
    from tracker_lite.config import load_config, with_overrides
    from tracker_lite.users.finetune import evaluate_checkpoint, latest_checkpoint
    cfg = with_overrides(load_config(runs / f"train-{a.train_steps}" / "config.json"), {"env.reattach_seed": r})
    res = evaluate_checkpoint(cfg, latest_checkpoint(runs / f"train-{a.train_steps}"), limit_steps=a.limit_steps,
                              repeats=score_repeats(a))
    out = {"mean": res["mean"], "std": res["std"], "zero_offset_deg": cfg.env.zero_offset_deg}
    atomic_write_text(path, json.dumps(out) + "\n")
    return out


def first_training(a, runs: Path, deployed: bool = False) -> dict:
    """The first training on its own fitting, scored as finetune scores its two; cached. Its final checkpoint (the
    residual everywhere), or with `deployed` its snapshot with its selection, as play runs it."""
    path = runs / f"first-{'deployed' if deployed else 'eval'}-{a.train_steps}{_x(score_repeats(a))}.json"
    if path.is_file():
        return json.loads(path.read_text())
    from tracker_lite.config import load_config
    from tracker_lite.users.finetune import evaluate_checkpoint, evaluate_deployed, latest_checkpoint, score_record
    base = runs / f"train-{a.train_steps}"
    cfg = load_config(base / "config.json")
    res = (evaluate_deployed(cfg, base, limit_steps=a.limit_steps, repeats=score_repeats(a)) if deployed else
           evaluate_checkpoint(cfg, latest_checkpoint(base), limit_steps=a.limit_steps, repeats=score_repeats(a)))
    out = score_record(res)
    atomic_write_text(path, json.dumps(out) + "\n")
    return out


def pid_reference(a, runs: Path, r: int) -> dict:
    """The shipped PID on the user's suite in the first fitting and in the re-fitting (re-zeroed); cached.

    A fixed controller's score says what the re-fitting itself does to the task: a re-fitting that costs
    the PID a lot (a muscle that now saturates below the targets) leaves fine-tuning a harder task than
    the first training had, whatever the learner does.
    """
    path = runs / f"pid-r{r}-{a.train_steps}-{a.finetune_steps}{_x(score_repeats(a))}.json"
    if path.is_file():
        return json.loads(path.read_text())
    from tracker_lite.config import load_config
    out = {key: _pid_score(load_config(run / "config.json"), a.limit_steps, score_repeats(a))
           for key, run in (("first", runs / f"train-{a.train_steps}"), ("refit", finetune_dir(a, runs, r)))}
    atomic_write_text(path, json.dumps(out) + "\n")
    return out


def finetune_scores(a, runs: Path, r: int, ft: dict) -> dict:
    """The fine-tune stage's before / after scores: its own finetune.json, or re-scored.

    With --score-repeats other than the stage's --eval-repeats, the same two checkpoints (the base run's
    final one and the fine-tune's last) are scored again in-process with that many passes, in the
    fine-tune run's own config (its re-measured zero offset, its fitting), exactly as `finetune` scores
    them; cached in the fine-tune folder as scores-x<N>.json. `ft` is the stage's finetune.json.
    """
    new = finetune_dir(a, runs, r)
    own = {"before": ft["before"], "after": ft["after"]}
    n = score_repeats(a)
    if n == ft.get("eval_repeats", a.eval_repeats) and ft.get("scored") != "deployed":   # a residual's are deployed
        return own
    path = new / f"scores{_x(score_repeats(a))}.json"
    if path.is_file():
        return json.loads(path.read_text())
    from tracker_lite.config import load_config
    from tracker_lite.users.finetune import evaluate_checkpoint, latest_checkpoint, score_record
    cfg = load_config(new / "config.json")
    base_ckpt = Path(ft["base_run"]) / "checkpoints" / f"ckpt-{int(ft['base_env_steps']):08d}.npz"
    score = lambda c, ckpt: score_record(evaluate_checkpoint(c, ckpt, limit_steps=a.limit_steps,   # noqa: E731
                                                             repeats=n))
    with tempfile.TemporaryDirectory() as tmp:
        if cfg.finetune.fitting_input:         # "before" is the base checkpoint widened as finetune widens its copy
            from tracker_lite.model.fitting import widen_fitting_input
            from tracker_lite.model.world_model import Dims
            base_ckpt = Path(shutil.copy(base_ckpt, Path(tmp) / base_ckpt.name))
            widen_fitting_input(base_ckpt, Dims.from_config(cfg))
        before = score(cfg, base_ckpt)
    kept_aside = sorted((new / "finetuned-checkpoints").glob("ckpt-*.npz"))     # before won: the fine-tuned ones
    out = {"before": before, "after": score(cfg, kept_aside[-1] if kept_aside else latest_checkpoint(new))}
    atomic_write_text(path, json.dumps(out) + "\n")
    return out


def deployed_scores(a, runs: Path, r: int, ft: dict) -> dict:
    """A residual's three Tracker cells as play would run them: each run's snapshot with its selection (run/select.py),
    not the checkpoint (the residual everywhere). "first": the first training in its fitting; "before": that policy
    in the re-fitting (re-zeroed as the fine-tune's config is); "after": the fine-tuned policy. finetune.json's own
    when finetune scored them so (its "scored": "deployed") with the same passes, else scored here (then "after" is
    the policy finetune kept); cached as deployed-x<N>.json in the fine-tune folder."""
    new, n = finetune_dir(a, runs, r), score_repeats(a)
    path = new / f"deployed{_x(n)}.json"
    if path.is_file():
        return json.loads(path.read_text())
    from tracker_lite.config import load_config
    from tracker_lite.users.finetune import evaluate_deployed, score_record
    score = lambda cfg, run: score_record(evaluate_deployed(cfg, run, limit_steps=a.limit_steps,   # noqa: E731
                                                            repeats=n))
    base, cfg = runs / f"train-{a.train_steps}", load_config(new / "config.json")
    if ft.get("scored") == "deployed" and n == ft.get("eval_repeats", a.eval_repeats):
        before, after = ft["before"], ft["after"]
    else:
        before, after = score(cfg, base), score(cfg, new)
    out = {"first": first_training(a, runs, deployed=True), "before": before, "after": after}
    atomic_write_text(path, json.dumps(out) + "\n")
    return out


def _pid_cell(cfg, gains_dir, limit_steps, repeats: int) -> dict:
    """A PID (gains from gains_dir/pid_gains.json) on the user's suite: per-trajectory MSE, mean over passes."""
    from tracker_lite.control import GAINS_FILE
    from tracker_lite.run.evaluate import evaluate_suite
    from tracker_lite.users.finetune import REPEAT_SEED_STRIDE
    passes = [evaluate_suite(cfg, "pid", "finger", seed=cfg.train.seed + REPEAT_SEED_STRIDE * k,
                             limit_steps=limit_steps, controller_run_dir=gains_dir) for k in range(repeats)]
    trajs = [{"name": t["name"], "mse": sum(p["trajectories"][i]["mse"] for p in passes) / repeats}
             for i, t in enumerate(passes[0]["trajectories"])]
    return {"mean": sum(t["mse"] for t in trajs) / len(trajs), "trajectories": trajs,
            "repeat_means": [p["mean"] for p in passes], "gains_file": str(Path(gains_dir) / GAINS_FILE)}


def _tuned_gains(cfg, folder: Path, budget_s: float) -> Path:
    """folder/pid_gains.json: the PID tuned with tune-pid's procedure for cfg's participant and fitting; cached."""
    from tracker_lite.control import GAINS_FILE
    from tracker_lite.control.tune import same_fitting, tune_pid
    from tracker_lite.hw.factory import make_env_for
    from tracker_lite.run.driver import run_episode
    path = folder / GAINS_FILE
    if not path.is_file() or not same_fitting(json.loads(path.read_text()), cfg):
        print(f"table2: tuning the PID for {cfg.env.user or cfg.env.participant} (fitting "
              f"{cfg.env.reattach_seed}) ...", file=sys.stderr, flush=True)
        rec = tune_pid(cfg, lambda: make_env_for(cfg, seed=0), run_episode, budget_s=budget_s, log=lambda m: None)
        folder.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, json.dumps(rec, indent=2, sort_keys=True) + "\n")
    return folder


def tuned_pid_cells(a, runs: Path, r: int, first_cfg, refit_cfg) -> dict:
    """The three PID cells of one participant, from the first fitting's and the re-fitting's configs.

    The PID tuned for the first fitting, scored there; in the re-fitting the same gains left untouched (what a
    lab keeps running after re-seating the glove), and the PID re-tuned for the re-fitting. The gains are cached
    per fitting in runs/pid-first/ and runs/pid-refit-r<R>/, so the pipeline and --pid-only share them.
    """
    g_first = _tuned_gains(first_cfg, runs / "pid-first", a.pid_budget_s)
    g_refit = _tuned_gains(refit_cfg, runs / f"pid-refit-r{r}", a.pid_budget_s)
    n = score_repeats(a)
    cells = {"first": _pid_cell(first_cfg, g_first, a.limit_steps, n),
             "untouched": _pid_cell(refit_cfg, g_first, a.limit_steps, n),
             "retuned": _pid_cell(refit_cfg, g_refit, a.limit_steps, n)}
    return {**cells, "gains": {"first": cells["first"]["gains_file"], "refit": cells["retuned"]["gains_file"]}}


def tuned_pid(a, runs: Path, r: int) -> dict:
    """The PID tuned per participant (tuned_pid_cells) in the configs the first training and the fine-tune ran in."""
    path = runs / f"pid-tuned-r{r}-{a.train_steps}-{a.finetune_steps}{_x(score_repeats(a))}.json"
    if path.is_file():
        return json.loads(path.read_text())
    from tracker_lite.config import load_config
    out = tuned_pid_cells(a, runs, r, load_config(runs / f"train-{a.train_steps}" / "config.json"),
                          load_config(finetune_dir(a, runs, r) / "config.json"))
    atomic_write_text(path, json.dumps(out) + "\n")
    return out


def first_fitting_config(a, p: str):
    """The first training's config, built as `train --user table2-<p> --preset P --steps N1 --seed S --reattach -1
    --set ...` (stage_commands) builds it: the preset, the user's profile (apply_profile), then the run's values.
    Once that training ran, its own config.json: a fine-tune since has moved the profile's offset to the re-fitting."""
    from tracker_lite.config import load_config, make_config, parse_set, with_overrides
    from tracker_lite.users.profile import load_profile
    from tracker_lite.users.ranges import apply_profile, check_fitting
    ran = Path(a.out) / "runs" / f"table2-{p}" / f"train-{a.train_steps}" / "config.json"
    if ran.is_file():
        return load_config(ran)
    profile = load_profile(f"table2-{p}")
    cfg = with_overrides(apply_profile(make_config(a.preset, parse_set(a.sets)), profile),
                         {"train.steps": a.train_steps, "train.seed": a.seed, "env.reattach_seed": -1})
    check_fitting(cfg, profile)                  # as train --user: the profile's offset is the first fitting's
    return cfg


def refit_config(a, p: str, r: int, first_cfg) -> tuple:
    """(config, rezero record) of the fine-tune `finetune --user table2-<p> --reattach R --base <first>` would run:
    its own rezeroed_config (the zero offset re-measured by the vented rest band), the profile left unwritten."""
    from tracker_lite.config import parse_set
    from tracker_lite.users.finetune import check_knobs, rezeroed_config
    from tracker_lite.users.profile import load_profile
    cfg, _, z = rezeroed_config(first_cfg, load_profile(f"table2-{p}"), a.finetune_preset, a.finetune_steps,
                                a.train_steps, None, r, check_knobs(parse_set(a.finetune_sets)))
    return cfg, z


def pid_only_row(a, p: str, r: int) -> dict:
    """One participant's three PID cells without a training: the configs the pipeline's two stages would run in."""
    from tracker_lite.control.tune import fitting_of
    runs = Path(a.out) / "runs" / f"table2-{p}"
    first_cfg = first_fitting_config(a, p)
    refit_cfg, z = refit_config(a, p, r, first_cfg)
    fittings = {"first": fitting_of(first_cfg), "refit": fitting_of(refit_cfg)}
    path = runs / f"pid-only-r{r}{_x(score_repeats(a))}{'-lim%d' % a.limit_steps if a.limit_steps else ''}.json"
    cached = json.loads(path.read_text()) if path.is_file() else None
    if cached is not None and cached.get("fittings") == fittings:   # a recalibrated profile scores afresh
        return cached
    row = {"participant": p, "reattach_seed": r, "fittings": fittings,
           "zero_offset_deg": {"first": first_cfg.env.zero_offset_deg, "refit": refit_cfg.env.zero_offset_deg},
           "rezero": z["message"], "tuned_pid": tuned_pid_cells(a, runs, r, first_cfg, refit_cfg)}
    atomic_write_text(path, json.dumps(row) + "\n")
    return row


def pid_only_table(rows: list[dict], a) -> list[str]:
    """The PID rows of Table II: tuned for the first fitting, then in the re-fitting untouched and re-tuned."""
    lines = [f"The PID of Table II without a training: tune-pid's procedure (refinement {a.pid_budget_s:g} s) on each "
             f"participant's calibrated range and limit; finger-suite mean MSE [deg^2], each trajectory the mean of "
             f"{score_repeats(a)} pass(es); ratio +/- one standard error, paired bootstrap over the suite's trajectories",
             "", "| participant | re-fitting | zero offset first / re-fitting [deg] | tuned PID (first fitting) | "
             "PID untouched (re-fitting) | PID re-tuned (re-fitting) | untouched / re-tuned |",
             "|---|---|---|---|---|---|---|"]
    gains = []
    for r in rows:
        t, z = r["tuned_pid"], r["zero_offset_deg"]
        lines.append(f"| {r['participant']} | {r['reattach_seed']} | {z['first']:+.2f} / {z['refit']:+.2f} | "
                     f"{t['first']['mean']:.2f} | {t['untouched']['mean']:.2f} | {t['retuned']['mean']:.2f} | "
                     f"{_vs(t['untouched'], t['retuned'])} |")
        g = {k: json.loads(Path(t["gains"][k]).read_text())["gains"] for k in ("first", "refit")}
        gains.append(f"- {r['participant']}: " + "; ".join(
            f"{k} kp {v['kp']:.3g}, ki {v['ki']:.3g}, kd {v['kd']:.3g}, kff {v['kff']:.3g}" for k, v in g.items()))
    lines += ["", "gains (first fitting; re-fitting):", *gains]
    return lines + ["", f"preset {a.preset}, fine-tune preset {a.finetune_preset}, seed {a.seed}"
                    + (f"; evaluation cut to {a.limit_steps} rows" if a.limit_steps else "")]


# Five simulated persons no tuning has used (random3, random4 and random7 appear in the docs and tests), fixed
# here before any of them was run or calibrated; `--unseen` reports Tracker against the tuned PID on each.
UNSEEN_PARTICIPANTS = ("random101", "random202", "random303", "random404", "random505")
FEASIBLE_PID_RATIO = 1.25      # a re-fitting may cost the shipped PID at most 25 % to count as feasible


def _pid_score(cfg, limit_steps, repeats: int = 1) -> float:
    """The shipped PID's finger-suite mean MSE, averaged over `repeats` passes (finetune's seeds)."""
    from tracker_lite.run.evaluate import evaluate_suite
    from tracker_lite.users.finetune import REPEAT_SEED_STRIDE
    means = [evaluate_suite(cfg, "pid", "finger", seed=cfg.train.seed + REPEAT_SEED_STRIDE * k,
                            limit_steps=limit_steps)["mean"] for k in range(repeats)]
    return float(sum(means) / len(means))


def pick_reattach(a, out: Path, first: int = 1, last: int = 30) -> int:
    """The first re-attachment seed whose re-fitting keeps the task feasible for every participant; cached.

    Feasible: with the zero offset re-measured the way `finetune` does, the shipped PID scores at most
    FEASIBLE_PID_RATIO x its first-fitting MSE on that participant's suite. A re-fitting that leaves a
    muscle saturating below the targets at the user's limit (seed 1 for p2: PID 2.9 -> 8.6 deg^2) asks
    fine-tuning for an accuracy no controller can reach, which is not what Table II measures.
    """
    path = out / f"reattach-auto{'-lim%d' % a.limit_steps if a.limit_steps else ''}.json"
    if path.is_file():
        return int(json.loads(path.read_text())["seed"])
    from tracker_lite.config import make_config, with_overrides
    from tracker_lite.hw.factory import make_env_for
    from tracker_lite.users.calibrate import measure_zero_offset
    from tracker_lite.users.profile import load_profile
    from tracker_lite.users.ranges import apply_profile
    base = make_config(a.preset)
    profiles = {p: load_profile(f"table2-{p}") for p in a.participants}

    def rezeroed(p, prof, seed):       # the fitting `seed` (-1: the first), zeroed by a vented rest as finetune does
        raw = with_overrides(base, {"env.participant": p, "env.reattach_seed": seed})
        z = measure_zero_offset(make_env_for(raw, seed=raw.train.seed), prof.rest_angle_deg)["zero_offset_deg"]
        return with_overrides(apply_profile(base, prof), {"env.reattach_seed": seed, "env.zero_offset_deg": z})

    # the first fitting is re-zeroed too: a fine-tune since the calibration has overwritten the profile's offset
    firsts = {p: _pid_score(rezeroed(p, prof, -1), a.limit_steps) for p, prof in profiles.items()}
    tried = []
    for seed in range(first, last + 1):
        row = {"seed": seed, "pid": {}}
        for p, prof in profiles.items():
            row["pid"][p] = _pid_score(rezeroed(p, prof, seed), a.limit_steps)
        tried.append(row)
        ok = all(row["pid"][p] <= FEASIBLE_PID_RATIO * firsts[p] for p in profiles)
        print(f"re-attachment seed {seed}: shipped PID " + ", ".join(
            f"{p} {firsts[p]:.1f} -> {row['pid'][p]:.1f}" for p in profiles) + (" (feasible)" if ok else ""),
            file=sys.stderr, flush=True)
        if ok:
            atomic_write_text(path, json.dumps({"seed": seed, "first_fitting_pid": firsts, "tried": tried,
                                                "rule": f"PID MSE on the re-fitting <= {FEASIBLE_PID_RATIO} x first "
                                                        "fitting"}, indent=2) + "\n")
            return seed
    raise SystemExit(f"table2: no re-attachment seed in {first}..{last} keeps the task feasible; give --reattach")


def collect(a, participants, reattach) -> list[dict]:
    rows = []
    for p, r in zip(participants, reattach):
        runs = Path(a.out) / "runs" / f"table2-{p}"
        summary = json.loads((runs / f"train-{a.train_steps}" / "summary.json").read_text())
        first = first_training(a, runs)
        stale = not_rezeroed(a, runs, r)
        ft = json.loads((finetune_dir(a, runs, r) / "finetune.json").read_text())
        sc = finetune_scores(a, runs, r, ft)
        ungated = None
        if is_residual(a):                   # the cells are what play runs; the checkpoints' beside them
            ungated = {"first": first["mean"], "reattached": sc["before"]["mean"], "finetuned": sc["after"]["mean"]}
            dep = deployed_scores(a, runs, r, ft)
            first, sc = dep["first"], {"before": dep["before"], "after": dep["after"]}
        prof = json.loads((Path(a.out) / "calibration" / f"table2-{p}.json").read_text())
        rows.append({"participant": p, "reattach_seed": r, "first": first, "ungated": ungated,
                     "first_env_steps": summary["env_steps"], "reattached": sc["before"], "finetuned": sc["after"],
                     "reattached_not_rezeroed": stale, "pid": pid_reference(a, runs, r),
                     "tuned_pid": tuned_pid(a, runs, r),
                     "finetune_env_steps": ft["finetune_env_steps"], "zero_offset_deg": ft["zero_offset_deg"],
                     "reachable_range_deg": prof["reachable_range_deg"],
                     "ok": sc["after"]["mean"] < sc["before"]["mean"] and sc["after"]["mean"] <= 1.1 * first["mean"]})
    return rows


def recovered(row: dict) -> float | None:
    """(re-attached - fine-tuned) / (re-attached - first): 1 = the first training's MSE again; None if nothing was lost."""
    first, before, after = row["first"]["mean"], row["reattached"]["mean"], row["finetuned"]["mean"]
    return None if before <= first else (before - after) / (before - first)


def ratio_noise(row: dict) -> tuple[float, float | None]:
    """(fine-tuned / first, its standard error from the passes' spread), None without repeated passes.

    Each cell is the mean of its passes' suite means, so its standard error is their std (ddof 1) / sqrt(n);
    the ratio's follows to first order: ratio * sqrt((se_a / a)^2 + (se_f / f)^2).
    """
    import math
    first, after = row["first"], row["finetuned"]
    ratio = after["mean"] / first["mean"]
    rel = []
    for cell in (first, after):
        reps = cell.get("repeat_means") or []
        if len(reps) < 2:
            return ratio, None
        m = sum(reps) / len(reps)
        sd = math.sqrt(sum((x - m) ** 2 for x in reps) / (len(reps) - 1))
        rel.append(sd / math.sqrt(len(reps)) / cell["mean"])
    return ratio, ratio * math.sqrt(sum(x * x for x in rel))


def _vs(cell: dict, pid: dict) -> str:
    """cell / pid, +/- its standard error (paired over the suite's trajectories)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from ratio import fmt_ratio, ratio_with_se
    return fmt_ratio(*ratio_with_se([[t["mse"] for t in cell["trajectories"]]], [t["mse"] for t in pid["trajectories"]]))


def tuned_pid_table(rows: list[dict]) -> list[str]:
    """Tracker against the PID tuned for each participant and fitting (item 1 of issue 26)."""
    lines = ["Tracker against the PID tuned for each participant and fitting (tune-pid's procedure on the user's "
             "range and limit); mean MSE [deg^2]; ratios +/- one standard error, paired bootstrap over the suite's "
             "trajectories:", "",
             "| participant | first training | tuned PID | **Tracker / tuned PID** | fine-tuned | PID untouched | "
             "PID re-tuned | fine-tuned / untouched | fine-tuned / re-tuned |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        t = r["tuned_pid"]
        lines.append(f"| {r['participant']} | {r['first']['mean']:.2f} | {t['first']['mean']:.2f} | "
                     f"**{_vs(r['first'], t['first'])}** | {r['finetuned']['mean']:.2f} | {t['untouched']['mean']:.2f} | "
                     f"{t['retuned']['mean']:.2f} | {_vs(r['finetuned'], t['untouched'])} | "
                     f"{_vs(r['finetuned'], t['retuned'])} |")
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from ratio import fmt_ratio, ratio_with_se
    if len(rows) > 1:
        both = ratio_with_se([[x["mse"] for r in rows for x in r["first"]["trajectories"]]],
                             [x["mse"] for r in rows for x in r["tuned_pid"]["first"]["trajectories"]])
        lines += ["", f"first training over all participants: Tracker / tuned PID {fmt_ratio(*both)} "
                      "(the target: <= 0.7 each)"]
    return lines


def per_trajectory_table(rows: list[dict]) -> list[str]:
    """Each kind of target of the finger suite (slow, faster, fast, step) against the tuned PID: a mean hides where
    a controller loses. First training / the PID tuned for the first fitting; fine-tuned / the PID re-tuned."""
    lines = ["Per trajectory (MSE [deg^2]; Tracker / tuned PID):", "",
             "| participant | trajectory | first training | tuned PID | first / PID | fine-tuned | PID re-tuned | "
             "fine-tuned / re-tuned |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        t = r["tuned_pid"]
        for i, x in enumerate(r["first"]["trajectories"]):
            a_, b = x["mse"], t["first"]["trajectories"][i]["mse"]
            c, d = r["finetuned"]["trajectories"][i]["mse"], t["retuned"]["trajectories"][i]["mse"]
            lines.append(f"| {r['participant']} | {x['name']} | {a_:.2f} | {b:.2f} | {a_ / b:.2f} | {c:.2f} | {d:.2f} | "
                         f"{c / d:.2f} |")
    return lines


def first_only_row(a, p: str) -> dict:
    """One participant's first training and the PID tuned for its first fitting, on the same suite and passes."""
    from tracker_lite.config import load_config
    runs = Path(a.out) / "runs" / f"table2-{p}"
    first = first_training(a, runs, deployed=True) if is_residual(a) else first_training(a, runs)
    cfg = load_config(runs / f"train-{a.train_steps}" / "config.json")
    path = runs / f"pid-tuned-first-{a.train_steps}{_x(score_repeats(a))}.json"
    if path.is_file():
        pid = json.loads(path.read_text())
    else:
        pid = _pid_cell(cfg, _tuned_gains(cfg, runs / "pid-first", a.pid_budget_s), a.limit_steps, score_repeats(a))
        atomic_write_text(path, json.dumps(pid) + "\n")
    env_steps = json.loads((runs / f"train-{a.train_steps}" / "summary.json").read_text())["env_steps"]
    return {"participant": p, "first": first, "tuned_pid": pid, "first_env_steps": env_steps}


def first_only_table(rows: list[dict], a) -> list[str]:
    """Tracker's first training against the PID tuned for each participant (issue 26, item 5: < 1.0 on 4 of 5)."""
    lines = [f"First training ({a.preset}, {a.train_steps} steps, seed {a.seed}) against the PID tuned for each "
             f"participant (tune-pid's procedure on the user's range and limit); finger-suite mean MSE [deg^2], each "
             f"trajectory the mean of {score_repeats(a)} pass(es); ratio +/- one standard error, paired bootstrap over "
             "the suite's trajectories", "",
             "| participant | Tracker | tuned PID | **Tracker / tuned PID** | below 1.0 |", "|---|---|---|---|---|"]
    below = 0
    for r in rows:
        below += r["first"]["mean"] < r["tuned_pid"]["mean"]
        lines.append(f"| {r['participant']} | {r['first']['mean']:.2f} | {r['tuned_pid']['mean']:.2f} | "
                     f"**{_vs(r['first'], r['tuned_pid'])}** | "
                     f"{'yes' if r['first']['mean'] < r['tuned_pid']['mean'] else 'no'} |")
    return lines + ["", f"Tracker below the tuned PID on {below} of {len(rows)}"]


def format_table(rows: list[dict], command: str, a) -> str:
    lines = ["Table II on the finger simulator: finger-suite MSE [deg^2], mean +/- std over its 4 trajectories "
             "(ddof 0)", "",
             "| participant | after first training | after re-attachment | after fine-tuning | fine-tuning below "
             "re-attached and within 10 % of first | (re-attached, zero offset not re-measured) | "
             "(shipped PID: first fitting / re-fitting) |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['participant']} (reattach seed {r['reattach_seed']}) | {_cell(r['first'])} | "
                     f"{_cell(r['reattached'])} | {_cell(r['finetuned'])} | {'yes' if r['ok'] else 'NO'} | "
                     f"{_cell(r['reattached_not_rezeroed'])} | {r['pid']['first']:.1f} / {r['pid']['refit']:.1f} |")
    shares = ", ".join(f"{r['participant']} " + ("-" if recovered(r) is None else f"{100 * recovered(r):.0f} %")
                       for r in rows)
    lines += ["", f"target met for {sum(r['ok'] for r in rows)} of {len(rows)}; share of the re-attachment loss "
                  f"that fine-tuning recovered (100 % = back to the first training): {shares}"]
    noise = [(r["participant"], *ratio_noise(r)) for r in rows]
    lines += ["", "fine-tuned / first (the target: <= 1.10), +/- its standard error from the passes' spread: "
              + ", ".join(f"{p} {q:.2f}" + ("" if se is None else f" +/- {se:.2f}") for p, q, se in noise)]
    ungated = [r for r in rows if r.get("ungated")]
    if ungated:
        lines += ["", "Tracker's cells are each run's deployed policy (the residual where its selection says, else the "
                  "PID); the same runs' checkpoints, the residual everywhere (first / re-attached / fine-tuned): "
                  + ", ".join(f"{r['participant']} {r['ungated']['first']:.2f} / {r['ungated']['reattached']:.2f} / "
                              f"{r['ungated']['finetuned']:.2f}" for r in ungated)]
    lines += ["", *tuned_pid_table(rows), "", *per_trajectory_table(rows)]
    lines += ["", "per trajectory (first / re-attached / fine-tuned):"]
    for r in rows:
        names = [t["name"] for t in r["reattached"]["trajectories"]]
        trio = zip(names, r["first"]["trajectories"], r["reattached"]["trajectories"], r["finetuned"]["trajectories"])
        cells = [f"{n} {f_['mse']:.1f}/{a_['mse']:.1f}/{b_['mse']:.1f}" for n, f_, a_, b_ in trio]
        lines.append(f"- {r['participant']}: {', '.join(cells)}; zero offset re-measured "
                     f"{r['zero_offset_deg']:+.2f} deg; calibrated reach {r['reachable_range_deg'][0]:.1f}.."
                     f"{r['reachable_range_deg'][1]:.1f} deg; env steps {r['first_env_steps']} + "
                     f"{r['finetune_env_steps']}")
    lines += ["", f"presets: first training {a.preset}, fine-tuning {a.finetune_preset}; seed {a.seed}; "
              f"train steps {a.train_steps}, fine-tune steps {a.finetune_steps}"
              + (f" with {', '.join(a.finetune_sets)}" if a.finetune_sets else "") + "; each cell the mean of "
              f"{score_repeats(a)} pass(es) over the suite"
              + (f"; evaluation cut to {a.limit_steps} rows" if a.limit_steps else ""), "",
              f"command: {command}"]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/table2", help="output folder (calibration/, runs/, logs/, table2.md)")
    ap.add_argument("--participants", nargs="+", default=["p1", "p2", "p3"])
    ap.add_argument("--unseen", action="store_true",
                    help=f"the five unseen random participants ({', '.join(UNSEEN_PARTICIPANTS)}) instead of --participants")
    ap.add_argument("--train-steps", type=int, default=36000, help="first training budget (paper: <= 36000)")
    ap.add_argument("--finetune-steps", type=int, default=9000, help="fine-tuning budget (paper: <= 9000)")
    ap.add_argument("--reattach", nargs="+", default=["auto"],
                    help="re-attachment seed (one, or one per participant), or 'auto': the first seed whose "
                         "re-fitting keeps the task feasible for all (see pick_reattach)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--preset", default="finger", help="first-training preset (finger+tiny or finger+debug: smoke)")
    ap.add_argument("--finetune-preset", default="finetune",
                    help="fine-tuning preset (finetune+tiny or finetune+debug: smoke)")
    ap.add_argument("--max-kpa", type=float, default=None, help="calibration pressure limit [the config's]")
    ap.add_argument("--limit-steps", type=int, default=None, help="cut the fine-tune evaluations to N rows (smoke)")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="config override for the first training")
    ap.add_argument("--finetune-set", dest="finetune_sets", action="append", default=[],
                    help="fine-tune knob override (finetune --set), e.g. ac.actor_ema=0.003")
    ap.add_argument("--jobs", type=int, default=1, help="participants trained at the same time")
    ap.add_argument("--pid-budget-s", type=float, default=120.0,
                    help="wall-clock budget of each tuned PID's refinement (tune-pid --budget-s)")
    ap.add_argument("--eval-repeats", type=int, default=3,
                    help="passes over the suite per cell; each trajectory's MSE is their mean (evaluation noise)")
    ap.add_argument("--score-repeats", type=int, default=None,
                    help="passes per cell of the table [--eval-repeats]: other than the fine-tune stage's, the same "
                         "checkpoints are scored again in-process with this many (a sharper figure, no retraining)")
    ap.add_argument("--first-only", action="store_true",
                    help="calibrate and train only; report the first training against the tuned PID (no re-fitting)")
    ap.add_argument("--pid-only", action="store_true",
                    help="no training: calibrate, choose the re-fitting, build the first fitting's and the re-fitting's "
                         "configs as train and finetune would, and score the PID tuned for each (OUT/table2-pid.md)")
    a = ap.parse_args()
    if a.unseen:
        a.participants = list(UNSEEN_PARTICIPANTS)
    if a.pid_only and a.first_only:
        ap.error("--pid-only and --first-only: give one")
    if min(a.eval_repeats, a.score_repeats or 1) < 1:
        ap.error("--eval-repeats and --score-repeats must be >= 1")
    if len(a.reattach) not in (1, len(a.participants)):
        ap.error("--reattach takes one seed or one per participant")
    if a.reattach != ["auto"] and not all(x.lstrip("-").isdigit() for x in a.reattach):
        ap.error(f"--reattach {' '.join(a.reattach)}: give integer seeds or 'auto'")
    if a.train_steps > 36000 or a.finetune_steps > 9000:
        print("note: budgets above the paper's (36000 / 9000 steps)", file=sys.stderr)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", TRACKER_LITE_CALIBRATION_DIR=str(out / "calibration"),
               TRACKER_LITE_RUNS=str(out / "runs"))
    os.environ.update(TRACKER_LITE_CALIBRATION_DIR=env["TRACKER_LITE_CALIBRATION_DIR"],
                      TRACKER_LITE_RUNS=env["TRACKER_LITE_RUNS"], OPENBLAS_NUM_THREADS="1")
    command = "OPENBLAS_NUM_THREADS=1 python benchmarks/table2.py " + shlex.join(sys.argv[1:])
    if a.first_only:
        chains = {p: stage_commands(p, a, 0)[:2] for p in a.participants}
        if is_residual(a):                           # calibrated first: the user's PID is tuned in the profile's frame
            run_chains({p: c[:1] for p, c in chains.items()}, max(1, a.jobs), env)
            chains = {p: with_tuned_bases(a, p, 0, c) for p, c in chains.items()}
        run_chains(chains, max(1, a.jobs), env)
        rows = [first_only_row(a, p) for p in a.participants]
        publish(out / "table2-first", "\n".join(first_only_table(rows, a) + ["", f"command: {command}"]),
                {"rows": rows, "command": command})
        return
    residual = is_residual(a) and not a.pid_only
    if a.reattach == ["auto"] or a.pid_only or residual:   # calibrate everyone first, then choose the re-fitting
        run_chains({p: stage_commands(p, a, 0)[:1] for p in a.participants}, max(1, a.jobs), env)
    if a.reattach == ["auto"]:
        a.reattach = [pick_reattach(a, out)]
    reattach = [int(x) for x in a.reattach] * (len(a.participants) if len(a.reattach) == 1 else 1)
    check_first_fitting(out, a.participants, a.train_steps, trained_ok=not a.pid_only)
    if a.pid_only:
        rows = [pid_only_row(a, p, r) for p, r in zip(a.participants, reattach)]
        publish(out / "table2-pid", "\n".join(pid_only_table(rows, a) + ["", f"command: {command}"]),
                {"rows": rows, "command": command})
        return
    chains = {p: stage_commands(p, a, r) for p, r in zip(a.participants, reattach)}
    if residual:
        chains = {p: with_tuned_bases(a, p, r, chains[p]) for p, r in zip(a.participants, reattach)}
    walls = run_chains(chains, max(1, a.jobs), env)
    rows = collect(a, a.participants, reattach)
    publish(out / "table2", format_table(rows, command, a), {"rows": rows, "command": command, "wall_s": walls})


def publish(stem: Path, text: str, record: dict) -> None:
    """The report as stem.md and its record as stem.json (both atomic), and the report on stdout."""
    atomic_write_text(stem.with_suffix(".md"), text + "\n")
    atomic_write_text(stem.with_suffix(".json"), json.dumps(record, indent=2) + "\n")
    print(text)


if __name__ == "__main__":
    main()
