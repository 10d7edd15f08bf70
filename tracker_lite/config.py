"""The one typed configuration of tracker-lite, with the paper's values as defaults.

Everything tunable lives here as frozen dataclasses. Presets are named sets of overrides;
`--set section.key=value` overrides are parsed against the field types and unknown keys or
wrong types are refused with a message that says what is wrong and how to fix it.
"""
from __future__ import annotations

import dataclasses
import json
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping
from .files import atomic_write_json


class ConfigError(ValueError):
    """A config key, value or preset is invalid."""


@dataclass(frozen=True)
class EnvConfig:
    preset: str = "manip"              # simulator preset: "manip" (2-link rig) or "finger" (human MCP)
    participant: str = "nominal"       # nominal | p1 | p2 | p3 | pf | pf12 | random<N> | rfric<N> (simulated person / rig)
    reattach_seed: int = -1            # -1: no re-attachment perturbation; else its seed
    control_period_s: float = 0.1      # paper: an action every 100 ms
    episode_steps: int = 200           # steps per training episode (20 s)
    p_limit_kpa: float = 300.0         # user's pressure limit per muscle (kPa gauge)
    rate_limit_kpa_s: float = 2000.0   # commanded-pressure slew per muscle (envs/safety.py, ARM's slew)
    sensor_noise: bool = True          # sensor noise on (off only in some tests)
    user: str = ""                     # calibrated user (calibration/<user>.json) whose frame and range apply; "" none
    zero_offset_deg: float = 0.0       # that user's sensor zero offset, subtracted from every measured angle
    zero_offset_source: str = ""       # where that offset comes from (the profile, when it was measured, how sure)
    hard_min_deg: float = 0.0          # that user's hard angle range (the safety supervisor's and ARM's), in the
    hard_max_deg: float = 0.0          # user's frame; both 0: the target range widened by 10 deg
    response_gain_deg_per_kpa: float = 0.0   # that user's calibrated response (envs/plausibility.py, fitted from the
    response_dead_kpa: float = 0.0     # profile's ramps): angle per kPa above the dead zone, the ramps' hysteresis
    response_hysteresis_deg: float = 0.0   # and the vented rest (user frame); gain 0: none calibrated (the
    response_rest_deg: float = 0.0     # simulator's statics, else a cautious generic response)
    response_extensor_gain_deg_per_kpa: float = 0.0   # the same for the extensor (the gain above is the flexor's)
    response_extensor_dead_kpa: float = 0.0
    response_noise_deg: float = 0.0    # the reading's noise at the calibration's vented rests (std); 0: not measured


@dataclass(frozen=True)
class TaskConfig:
    lookahead: int = 3                 # paper: l = 3 future steps of (angle, velocity) in tau_t
    alpha: float = 40.0                # paper: angle-error scale (deg)
    beta: float = 1000.0               # paper: weight divisor of the velocity-sign indicator
    gamma: float = 50000.0             # paper: pressure scale, pressures in the wire unit 0.1 kPa
    angle_min_deg: float = -25.0       # training-trajectory range (manip: -25..40, finger: 0..40)
    angle_max_deg: float = 40.0
    angle_scale_deg: float = 40.0      # observation normalisation: angle / 40 deg
    velocity_scale_dps: float = 100.0  # observation normalisation of angular velocity
    max_speed_dps: float = 400.0       # trajectories faster than this are refused


@dataclass(frozen=True)
class ModelConfig:
    deter: int = 64                    # GRU state size (sized for a one-core Pi learner: tracker-lite bench)
    stoch_groups: int = 8              # discrete latent: groups x classes
    stoch_classes: int = 8
    hidden: int = 64                   # width of every MLP
    layers: int = 2                    # depth of encoder / decoder / reward MLPs
    kl_balance: float = 0.8            # DreamerV2 KL balancing
    free_nats: float = 0.1             # applied after averaging (DreamerV2: 1.0; 8x8 latents carry about 0.8 nat)
    kl_scale: float = 1.0
    decoder_loss_scale: float = 100.0  # weight of the observation loss: a unit-variance Gaussian over 4 normalised
                                       # dims is too weak a signal for degree-level precision (benchmarks/bench_world_model.py)
    reward_loss_scale: float = 100.0   # weight of the reward head's loss (rewards are small numbers)
    condition_on_tau: bool = True      # Tracker; False = the paper's ablation: plain DreamerV2 with tau_t
                                       # appended to the observation, reward/actor/critic unconditioned
    lr: float = 4e-4                   # paper: world-model learning rate
    eps: float = 1e-5
    clip: float = 100.0                # global-norm gradient clip
    weight_decay: float = 0.0


@dataclass(frozen=True)
class ActorCriticConfig:
    horizon: int = 50                  # paper: imagined sequence length 50
    discount: float = 0.99
    lam: float = 0.95                  # lambda-return
    actor_lr: float = 4e-4             # paper
    critic_lr: float = 2e-4            # paper
    eps: float = 1e-5
    clip: float = 100.0
    entropy: float = 1e-4
    slow_critic_every: int = 100       # hard copy of the critic every N updates
    actor_ema: float = 0.0             # > 0: the deployed (evaluated, snapshotted) policy is an exponential
                                       # average of the actor with this rate per update; 0: the actor itself
    start_states: int = 64             # random subset of posterior start states (0: all B*T); sized for the
                                       # one-core learner budget (tracker-lite bench)
    hidden: int = 64
    layers: int = 2
    reward_source: str = "decoded"     # imagined reward: the paper's formula on the decoded observation, its optimum
                                       # where the decoded angle meets the target (docs/results.md, deviations);
                                       # "head": the learnt reward head (the paper; it trains either way, for
                                       # `eval --world-model`, and the DreamerV2 ablation needs it)
    controller: str = "tracker"        # "tracker": the actor's action is the command (the paper); "tracker+pid": the
                                       # command is the tuned PID's plus the actor's bounded residual, and imagination
                                       # runs the same PID on the decoded observation (docs/results.md, residual)
    residual_kpa: float = 75.0         # tracker+pid: the residual's bound per muscle, kPa (the actor's [-1, 1] scaled)
    residual_horizon: int = 15         # tracker+pid: imagined steps, along the replay's own targets, so that they fit
                                       # in a replay window after the PID's warm-up (<= train.seq_len - 1 - 10)

    @property
    def imagined_steps(self) -> int:
        """The imagination horizon H of this controller: `horizon` for the paper's actor, else `residual_horizon`."""
        return self.residual_horizon if self.controller == "tracker+pid" else self.horizon


@dataclass(frozen=True)
class TrainConfig:
    seed: int = 0
    steps: int = 24000                 # environment steps (paper: 40 min at 10 Hz)
    batch: int = 16
    seq_len: int = 50
    prefill_steps: int = 1000          # exploratory steps before learning starts
    pretrain_updates: int = 100        # world-model-only updates once prefill ends (DreamerV2: 100), so the
                                       # actor's first gradients do not come through an untrained model
    train_ratio: float = 0.5           # learner updates per environment step (DreamerV2: 0.2 at batch 16 x 50)
    eval_every: int = 2000             # env steps between evaluations on the suite, on the simulator
    rig_eval_every: int = 0            # on a rig: env steps between evaluations there, run between training episodes
                                       # (the rig is collecting); 0, the default: none, the final evaluation only
    checkpoint_every: int = 2000
    keep_checkpoints: int = 3
    replay_capacity: int = 1_000_000   # steps
    chunk_len: int = 100               # replay files hold at most this many steps
    lr_final_fraction: float = 1.0     # all three learning rates fall linearly from x1 to this fraction over the
    lr_decay_steps: int = 0            # last lr_decay_steps env steps of train.steps (all of them if fewer);
                                       # 1.0 or 0 steps = constant (the paper)
    snapshot_every_s: float = 5.0      # learner publishes a policy snapshot this often
    ratio_floor: float = 0.0           # threaded runtime: below this many updates per env step the collector
                                       # holds (vented) between episodes until the learner catches up; 0 = never
    switch_interval_s: float = 0.0002  # threaded runtime: sys.setswitchinterval while both threads run
    report_every_s: float = 10.0       # threaded runtime: seconds between progress lines / metrics records
    rt_priority: int = 10              # threaded runtime: SCHED_FIFO priority of the collector thread (Linux,
                                       # needs root or CAP_SYS_NICE; falls back to normal scheduling); 0 = off


@dataclass(frozen=True)
class FinetuneConfig:
    """Fine-tuning after the glove was re-fitted: the run's replay holds this fitting's chunks and the
    base run's (an earlier fitting); one model learns from both (model/fitting.py)."""

    this_fitting_share: float = 0.0    # share of each batch drawn from this fitting's chunks rather than the
                                       # earlier fittings' (run/replay.py); 0 = uniform over all chunks
    start_in_this_fitting: bool = False   # imagination starts only from this fitting's posterior states (the
                                       # world model still trains on every row)
    fitting_input: bool = False        # a 0/1 input c to the transition: 1 on this fitting's sequences (and when
                                       # acting), 0 on an earlier fitting's; its weights start at zero
    fitting_gain: bool = False         # with fitting_input: also c * a_{t-1} as an input, this fitting's own
                                       # action weights (a re-fitting changes the muscles' moment arms)


@dataclass(frozen=True)
class Config:
    env: EnvConfig = field(default_factory=EnvConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    ac: ActorCriticConfig = field(default_factory=ActorCriticConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)
    preset: str = "default"


# Keys that moved into the finetune section: run directories and --set options that use the
# earlier names keep working.
RENAMED_KEYS = {"train.recent_fraction": "finetune.this_fitting_share",
                "ac.start_recent": "finetune.start_in_this_fitting",
                "model.fitting_input": "finetune.fitting_input",
                "model.fitting_gain": "finetune.fitting_gain"}


PRESETS: dict[str, dict[str, Any]] = {
    "default": {},
    "manip": {"env.preset": "manip"},  # the two-link manipulator (experiment I); same as default today
    "finger": {
        "env.preset": "finger", "env.participant": "p1",
        "task.angle_min_deg": 0.0, "task.angle_max_deg": 40.0, "train.steps": 36000,
        "ac.actor_ema": 0.003,         # a steady end: deploy an average of the actor and let the learning rates
        "train.lr_decay_steps": 9000,  # fall to 0 over the last 9,000 steps (the paper: constant), so the run
        "train.lr_final_fraction": 0.0,   # ends at its level, not on an oscillation's draw: docs/results.md, Table II
    },
    "finetune": {"train.steps": 9000, "train.prefill_steps": 0, "finetune.this_fitting_share": 0.5,
                 "ac.actor_ema": 0.003,     # deploy an average of the actor, let the learning rates fall to 0
                 "train.lr_final_fraction": 0.0,    # over the fine-tune, and dream only from the new fitting's
                 "finetune.start_in_this_fitting": True,           # states (the world model keeps both): docs/results.md, Table II
                 "finetune.fitting_input": True,       # tell the model which fitting each sequence comes from, and
                 "finetune.fitting_gain": True},       # give the new one its own action weights: docs/results.md, Table II
    "pi4": {                           # the recipe a Pi 4 core holds at train_ratio 0.5: the residual controller
        "ac.controller": "tracker+pid",  # imagining 10 steps from 32 start states, 0.50x the default update
        "ac.residual_horizon": 10,       # (0.56 updates per step, against 0.42 at 15 and 64); its control figures
        "ac.start_states": 32,           # (suite MSE 1-11 % above the residual's): docs/raspberry-pi.md, section 8
    },
    "tiny": {                          # mechanics only (tests of loops, files, threads): seconds, learns nothing
        "model.deter": 16, "model.stoch_groups": 4, "model.stoch_classes": 4,
        "model.hidden": 16, "model.layers": 1, "ac.hidden": 16, "ac.layers": 1,
        "ac.horizon": 8, "ac.residual_horizon": 4, "ac.start_states": 32, "train.steps": 600, "train.batch": 4,
        "train.seq_len": 16, "train.prefill_steps": 200, "train.pretrain_updates": 20, "train.train_ratio": 0.1,
        "train.eval_every": 300, "train.checkpoint_every": 300, "env.episode_steps": 100,
    },
    "debug": {                         # a whole train + eval in well under a minute of CPU (CI runs it)
        "ac.horizon": 15, "ac.start_states": 32, "train.steps": 2000, "train.batch": 8,
        "train.seq_len": 32, "train.prefill_steps": 800, "train.pretrain_updates": 50,
        "train.eval_every": 1000, "train.checkpoint_every": 1000,
    },
}


def _section_types(section_cls: type) -> dict[str, type]:
    return typing.get_type_hints(section_cls)


def _coerce(key: str, raw: Any, typ: type) -> Any:
    """Convert `raw` (a string from the CLI or a JSON value) to `typ`, or raise ConfigError."""
    if isinstance(raw, str):
        text = raw.strip()
        try:
            if typ is bool:
                low = text.lower()
                if low in ("1", "true", "yes", "on"):
                    return True
                if low in ("0", "false", "no", "off"):
                    return False
                raise ValueError
            if typ is int:
                return int(text)
            if typ is float:
                val = float(text)
                if val != val or val in (float("inf"), float("-inf")):
                    raise ValueError
                return val
            if typ is str:
                return text
        except ValueError:
            what = "a finite number" if typ is float else f"a value of type {typ.__name__}"
            raise ConfigError(f"{key}={raw!r}: expected {what}") from None
    if typ is float and isinstance(raw, int) and not isinstance(raw, bool):
        return float(raw)
    if typ is bool and not isinstance(raw, bool):
        raise ConfigError(f"{key}={raw!r}: expected true or false")
    if not isinstance(raw, typ) or (typ is int and isinstance(raw, bool)):
        raise ConfigError(f"{key}={raw!r}: expected a value of type {typ.__name__}")
    return raw


def config_value(cfg: Config, key: str) -> Any:
    """The value of a dotted key (`"ac.actor_ema"`) in `cfg`."""
    sec, name = RENAMED_KEYS.get(key, key).split(".", 1)
    return getattr(getattr(cfg, sec), name)


def with_overrides(cfg: Config, overrides: Mapping[str, Any]) -> Config:
    """Return `cfg` with dotted overrides (`"model.deter": "64"`) applied and type-checked."""
    sections = {f.name: f for f in dataclasses.fields(Config) if f.name != "preset"}
    changes: dict[str, dict[str, Any]] = {}
    for key, raw in overrides.items():
        key = RENAMED_KEYS.get(key, key)
        if "." not in key:
            raise ConfigError(f"unknown config key {key!r}: use section.key, sections are {sorted(sections)}")
        sec, name = key.split(".", 1)
        if sec not in sections:
            raise ConfigError(f"unknown config section {sec!r} in {key!r}: sections are {sorted(sections)}")
        types = _section_types(type(getattr(cfg, sec)))
        if name not in types:
            raise ConfigError(f"unknown config key {key!r}: {sec} has {', '.join(sorted(types))}")
        changes.setdefault(sec, {})[name] = _coerce(key, raw, types[name])
    new = {sec: dataclasses.replace(getattr(cfg, sec), **kv) for sec, kv in changes.items()}
    out = dataclasses.replace(cfg, **new)
    validate(out)
    return out


def parse_set(items: typing.Iterable[str]) -> dict[str, str]:
    """Parse `key=value` strings from `--set` options."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected key=value, for example --set model.deter=64")
        k, v = item.split("=", 1)
        out[k.strip()] = v
    return out


def make_config(preset: str = "default", overrides: Mapping[str, Any] | None = None) -> Config:
    """Build the config of a named preset (names may be joined: 'finger+debug'), then overrides."""
    cfg = Config()
    names = [p for p in preset.split("+") if p]
    merged: dict[str, Any] = {}
    for name in names:
        if name not in PRESETS:
            raise ConfigError(f"unknown preset {name!r}: choose from {', '.join(sorted(PRESETS))}")
        merged.update(PRESETS[name])
    cfg = with_overrides(cfg, merged)
    cfg = dataclasses.replace(cfg, preset=preset)
    return with_overrides(cfg, overrides or {})


def validate(cfg: Config) -> None:
    """Check values that types alone cannot; raise ConfigError naming the key."""
    checks = [
        ("env.preset", cfg.env.preset in ("manip", "finger"), "must be 'manip' or 'finger'"),
        ("env.control_period_s", cfg.env.control_period_s > 0, "must be > 0"),
        ("env.episode_steps", cfg.env.episode_steps >= 2, "must be >= 2"),
        ("env.p_limit_kpa", 0 < cfg.env.p_limit_kpa <= 500, "must be in (0, 500] kPa"),
        ("env.rate_limit_kpa_s", 0 < cfg.env.rate_limit_kpa_s <= 10000, "must be in (0, 10000] kPa/s"),
        ("env.user", cfg.env.user == "" or (len(cfg.env.user) <= 32 and cfg.env.user.replace("-", "").replace("_", "").isascii()
                                            and cfg.env.user.replace("-", "").replace("_", "").isalnum()),
         "must be empty or a plain name (letters, digits, '-', '_', at most 32)"),
        ("env.zero_offset_deg", abs(cfg.env.zero_offset_deg) <= 30, "must be in [-30, 30] deg (and finite)"),
        ("env.hard_max_deg", (cfg.env.hard_min_deg == cfg.env.hard_max_deg == 0.0)
         or cfg.env.hard_min_deg < cfg.env.hard_max_deg, "must exceed env.hard_min_deg (or both 0: the default)"),
        ("task.lookahead", cfg.task.lookahead >= 1, "must be >= 1"),
        ("task.angle_max_deg", cfg.task.angle_max_deg > cfg.task.angle_min_deg, "must exceed task.angle_min_deg"),
        ("model.deter", cfg.model.deter >= 1, "must be >= 1"),
        ("model.kl_balance", 0 <= cfg.model.kl_balance <= 1, "must be in [0, 1]"),
        ("finetune.fitting_gain", cfg.finetune.fitting_input or not cfg.finetune.fitting_gain,
         "needs finetune.fitting_input=true (it gates the action by that input): set both, or also "
         "--set finetune.fitting_gain=false"),
        ("ac.horizon", cfg.ac.horizon >= 1, "must be >= 1"),
        ("ac.actor_ema", 0 <= cfg.ac.actor_ema < 1, "must be in [0, 1)"),
        ("ac.reward_source", cfg.ac.reward_source in ("head", "decoded"), "must be 'head' or 'decoded'"),
        ("ac.controller", cfg.ac.controller in CONTROLLERS, f"must be one of {', '.join(CONTROLLERS)}"),
        ("ac.residual_kpa", cfg.ac.controller != "tracker+pid" or 0 < cfg.ac.residual_kpa <= cfg.env.p_limit_kpa,
         "must be in (0, env.p_limit_kpa] kPa"),
        ("ac.residual_horizon", cfg.ac.controller != "tracker+pid"
         or 1 <= cfg.ac.residual_horizon <= cfg.train.seq_len - 1 - PID_WARMUP_STEPS,
         f"must be in [1, train.seq_len - 1 - {PID_WARMUP_STEPS}] = [1, {cfg.train.seq_len - 1 - PID_WARMUP_STEPS}]: "
         f"tracker+pid imagines along the replay's own targets from states whose PID has warmed up "
         f"(or raise train.seq_len)"),
        ("ac.controller", cfg.ac.controller != "tracker+pid" or cfg.ac.reward_source == "decoded",
         "'tracker+pid' runs the PID on the decoded observation: it needs ac.reward_source=decoded"),
        ("ac.reward_source", cfg.ac.reward_source == "head" or cfg.model.condition_on_tau,
         "'decoded' needs the target in tau (model.condition_on_tau=true): set ac.reward_source=head for the ablation"),
        ("finetune.this_fitting_share", 0 <= cfg.finetune.this_fitting_share <= 1, "must be in [0, 1]"),
        ("train.lr_final_fraction", 0 <= cfg.train.lr_final_fraction <= 1, "must be in [0, 1]"),
        ("train.lr_decay_steps", cfg.train.lr_decay_steps >= 0, "must be >= 0"),
        ("ac.lam", 0 <= cfg.ac.lam <= 1, "must be in [0, 1]"),
        ("ac.discount", 0 < cfg.ac.discount <= 1, "must be in (0, 1]"),
        ("train.batch", cfg.train.batch >= 1, "must be >= 1"),
        ("train.seq_len", cfg.train.seq_len >= 2, "must be >= 2"),
        ("train.train_ratio", cfg.train.train_ratio >= 0, "must be >= 0"),
        ("train.chunk_len", cfg.train.chunk_len >= cfg.train.seq_len, "must be >= train.seq_len"),
        ("train.ratio_floor", 0 <= cfg.train.ratio_floor <= max(cfg.train.train_ratio, 0.0),
         "must be in [0, train.train_ratio] (the floor cannot exceed the cap)"),
        ("train.switch_interval_s", 0 < cfg.train.switch_interval_s <= 0.1, "must be in (0, 0.1] s"),
        ("train.rt_priority", 0 <= cfg.train.rt_priority <= 99, "must be in [0, 99] (0: no real-time priority)"),
    ]
    _check_numbers(cfg)
    for key, ok, why in checks:
        if not ok:
            raise ConfigError(f"{key}: {why}")


PID_WARMUP_STEPS = 10     # tracker+pid: a replay window that starts mid-episode gives the PID's integral 1 s to settle
CONTROLLERS = ("tracker", "tracker+pid")     # ac.controller: what the learnt actor's output is


SIGNED = {"env.zero_offset_deg", "env.hard_min_deg", "env.hard_max_deg", "task.angle_min_deg", "task.angle_max_deg",
          "env.response_rest_deg"}                                           # may be below 0
POSITIVE = {"model.stoch_groups", "model.stoch_classes", "model.hidden", "ac.hidden", "train.keep_checkpoints",
            "train.replay_capacity"}                                         # sizes; 0 makes no model or no file


def _check_numbers(cfg: Config) -> None:
    """Every number finite (a run's config.json can hold NaN) and, unless signed, >= 0; sizes >= 1."""
    for sec in (f.name for f in dataclasses.fields(Config) if f.name != "preset"):
        for f in dataclasses.fields(getattr(cfg, sec)):
            key, v = f"{sec}.{f.name}", getattr(getattr(cfg, sec), f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                continue
            if not math.isfinite(v):
                raise ConfigError(f"{key}={v!r}: must be a finite number")
            if key == "env.reattach_seed":
                if v < -1:
                    raise ConfigError(f"{key}={v}: must be -1 (no re-attachment) or a seed >= 0")
            elif key in POSITIVE and v < 1:
                raise ConfigError(f"{key}={v}: must be >= 1")
            elif key not in SIGNED and v < 0:
                raise ConfigError(f"{key}={v}: must be >= 0")


def to_dict(cfg: Config) -> dict[str, Any]:
    return dataclasses.asdict(cfg)


def from_dict(d: Mapping[str, Any]) -> Config:
    """Rebuild a Config from `to_dict` output (e.g. a run's config.json), type-checked."""
    flat = {}
    for sec, kv in d.items():
        if sec == "preset":
            continue
        if not isinstance(kv, Mapping):
            raise ConfigError(f"config section {sec!r} must be a mapping")
        for k, v in kv.items():
            flat[f"{sec}.{k}"] = v
    # A run directory's config.json may give the decay's start step (train.lr_decay_start) instead of its
    # length: it loads with the same schedule, so every run directory keeps loading.
    if "train.lr_decay_start" in flat:
        start = flat.pop("train.lr_decay_start")
        steps = flat.get("train.steps", TrainConfig.steps)
        constant = flat.get("train.lr_final_fraction", TrainConfig.lr_final_fraction) >= 1
        if not (isinstance(start, int) and isinstance(steps, int)):
            raise ConfigError(f"train.lr_decay_start={start!r}: expected an integer, the env step "
                              "the learning rates start to fall at (or give train.lr_decay_steps instead)")
        flat.setdefault("train.lr_decay_steps", 0 if constant else max(0, steps - start))
    # A run directory written before ac.reward_source existed imagined its rewards with the learnt head.
    if any(k.startswith("ac.") for k in flat):
        flat.setdefault("ac.reward_source", "head")
    for key, (default, meaning) in DROPPED_KEYS.items():      # not keys of this config: harmless at their default
        value = flat.pop(key, default)
        if value != default:
            raise ConfigError(f"{key}={value!r}: this run {meaning}, which this tracker-lite does not support; "
                              "train a new run")
    cfg = with_overrides(Config(), flat)
    return dataclasses.replace(cfg, preset=str(d.get("preset", "default")))


# Keys a run directory may hold that this config does not have; at their default value they changed nothing.
DROPPED_KEYS = {
    "train.mean_action_share": (0.0, "acted part of its training episodes with the policy's mean action"),
    "model.unimix": (0.0, "mixed the latent probabilities with a uniform distribution"),
}


def save_config(cfg: Config, run_dir: Path) -> Path:
    return atomic_write_json(Path(run_dir) / "config.json", to_dict(cfg))


def load_config(path: Path) -> Config:
    try:
        d = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise ConfigError(f"{path}: cannot read config ({e})") from e
    return from_dict(d)
