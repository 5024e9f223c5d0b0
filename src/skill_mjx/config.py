"""One typed, frozen config; strict loading from experiment files (YAML or
TOML, data only) and ``key=value`` overrides.

Defaults are the paper's Table 1 where it gives a value. Unknown keys fail
with the closest known key suggested; values are type-checked and
range-checked; every problem is a `ConfigError` with a one-line message.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import tomllib
import typing
from pathlib import Path
from typing import Any

import yaml


class ConfigError(ValueError):
    """A config value or file is invalid; the message names the problem."""


@dataclasses.dataclass(frozen=True)
class Config:
    # what to train
    task: str = "pointmass-4goal"
    seed: int = 0
    total_env_steps: int = 200_000
    # embedding (Table 1: 3-D Gaussian; Bernoulli: 3 bits, Concrete temperature 0.5)
    embedding: str = "gaussian"  # bernoulli; taskid / none for the transfer baselines
    latent_dim: int = 3
    temperature: float = 0.5
    z_period: int = 0  # steps z is held; 0 = the whole episode
    # acting
    num_envs: int = 16
    devices: int = 1  # data-parallel shards, one per device (skill_mjx.parallel); 0 = all (of all processes)
    episode_length: int = 0  # 0 = the task's own
    place_scale: float = 0.0  # arm tasks: tanh length scale (m) of the pretraining rewards' place term; 0 = the task's own (0.1)
    grasp_bonus: float = 0.0  # arm tasks: the pretraining rewards gain this a step while 2 fingers touch the block; 0 = none
    # replay and learning (Table 1: buffer 1e5, minibatch 32, γ 0.99, Adam 1e-4)
    replay_capacity: int = 100_000
    batch_size: int = 32
    seq_len: int = 10  # N: transitions per Retrace sequence
    history: int = 5  # H: inference segment is H+1 states
    learning_starts: int = 1_000  # transitions in replay before updates begin
    updates_per_iter: int = 1  # learner updates per env step of all envs
    chunk_iters: int = 100  # env steps of all envs per compiled chunk
    gamma: float = 0.99
    retrace_lambda: float = 1.0
    trace_z_ratio: str = "per_draw"  # or "every_step" (paper Eq. 7 literally)
    # entropy weights (Table 1) — traced, sweepable
    alpha1: float = 1e-4
    alpha2: float = 1e-5
    alpha3: float = 1e-4
    lr_alpha3: float = 0.0  # > 0: α3 tuned toward target_entropy (SAC's rule; learner.alpha_step); 0 = fixed. Static
    target_entropy: float = -1.0  # nats per action dimension: the target H[π] is this times the action size. Static
    lr_alpha1: float = 0.0  # > 0: α1 tuned toward target_embedding_entropy by the same rule; 0 = fixed. Static
    target_embedding_entropy: float = 1.0  # nats per latent dimension: the target H[p(z|t)] is this times latent_dim. Static
    # optimisation — traced, sweepable
    lr_policy: float = 1e-4
    lr_q: float = 1e-4
    lr_inference: float = 1e-4
    lr_embedding: float = 0.0  # Adam step of p(z|t); 0 = lr_policy (one actor optimiser, Table 1)
    lr_embedding_switch: float = 0.0  # updates at lr_policy before p(z|t) moves to lr_embedding (0: from the start)
    max_grad_norm: float = 0.0  # 0 = no clipping
    target_update: str = "polyak"  # or "copy"
    tau: float = 0.005  # Polyak rate
    target_period: int = 100  # updates between copies when target_update = "copy"
    # networks (Table 1)
    policy_hidden: tuple[int, ...] = (100, 100)
    q_hidden: tuple[int, ...] = (200, 200)
    q_critics: int = 1  # critics; ≥ 2: clipped double-Q (targets and the SVG step use their minimum; TD3/SAC). 1 = the paper's
    inference_hidden: tuple[int, ...] = (100, 100)
    inference_action: bool = True  # q(z|a, s^H) (Eq. 3); False: q(z|s^H), states only (Fig. 1)
    normalize_obs: bool = True
    compute_dtype: str = "float32"  # hidden layers' arithmetic; "bfloat16": mixed precision (params, outputs, losses f32)
    std_bound: str = "clip"  # how π's and the Gaussian p(z|t) / q(z|.)'s log std stay in [-5, 2]: "clip" or "soft" (networks.bound_log_std)
    embedding_log_std_max: float = 2.0  # upper bound of the Gaussian p(z|t)'s log std (q(z|.) and π keep 2), in (-5, 2]
    fold_bias: bool = True  # each layer's bias inside its matmul ([x, 1] @ [W; b]): same params, fewer GPU kernels (networks.FoldedDense); False: nn.Dense
    # evaluation (fixed protocol, skill_mjx.evaluation) and output
    eval_every: int = 20_000  # env steps between evaluations; 0 = only at the end
    eval_episodes: int = 4  # episodes per embedding sample
    eval_samples: int = 8  # embedding samples per task
    checkpoint_every: int = 0  # env steps between full-state checkpoints; 0 = only the final one
    checkpoint_keep: int = 3  # newest checkpoints kept
    time_limit_s: float = 0.0  # wall-clock cap of the training loop (compile included); 0 = none
    run_dir: str = "runs"
    run_name: str = ""  # "" = <task>-<timestamp>

    def __post_init__(self):
        validate(self)

    def replace(self, **kw) -> "Config":
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict[str, Any]:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v) for f in dataclasses.fields(self)}


FIELDS = {f.name: f for f in dataclasses.fields(Config)}
_HINTS = typing.get_type_hints(Config)
_CHOICES = {
    "embedding": ("gaussian", "bernoulli", "taskid", "none"),
    "trace_z_ratio": ("per_draw", "every_step"),
    "target_update": ("polyak", "copy"),
    "compute_dtype": ("float32", "bfloat16"),
    "std_bound": ("clip", "soft"),
}
_POSITIVE = (
    "total_env_steps", "latent_dim", "temperature", "num_envs", "replay_capacity", "batch_size", "seq_len",
    "updates_per_iter", "chunk_iters", "target_period", "q_critics", "eval_episodes", "eval_samples", "checkpoint_keep", "lr_policy", "lr_q", "lr_inference",
)
_NON_NEGATIVE = ("devices", "checkpoint_every", "eval_every", "z_period", "episode_length", "place_scale", "grasp_bonus", "history", "learning_starts", "alpha1", "alpha2", "alpha3", "max_grad_norm", "seed", "lr_embedding", "lr_embedding_switch", "time_limit_s", "lr_alpha3", "lr_alpha1")


# the settings a resumed run or sweep may change (`pretrain --resume`, `sweep --resume`); the rest are its own
RESUME_MAY_CHANGE = frozenset({"total_env_steps", "checkpoint_every", "checkpoint_keep", "time_limit_s"})


def check_resume_changes(changes: dict) -> None:
    """Raise ConfigError naming the settings of `changes` that a resume may not change."""
    if frozen := sorted(set(changes) - RESUME_MAY_CHANGE):
        raise ConfigError(f"cannot change {', '.join(frozen)} when resuming; only {', '.join(sorted(RESUME_MAY_CHANGE))}")


ALPHA_RANGE = (1e-8, 10.0)  # where a tuned α3 or α1 (lr_alpha3, lr_alpha1 > 0) is kept (learner.alpha_step)
_BERNOULLI_MAX_ENTROPY = math.log(2.0)  # nats: a bit's most
_INT_LIMIT = 2**31  # ints end up as int32 on the device (and seed in PRNGKey)


def _show(value: Any) -> str:
    """A short repr for messages (huge integers have no decimal repr beyond 4300 digits)."""
    try:
        text = repr(value)
    except ValueError:
        return f"<an integer of {value.bit_length()} bits>" if isinstance(value, int) else f"<a {type(value).__name__}>"
    return text if len(text) <= 200 else text[:200] + "..."


def validate(cfg: Config) -> None:
    for name, hint in _HINTS.items():  # checked first: later messages print these values
        value = getattr(cfg, name)
        if hint is float and not math.isfinite(value):
            raise ConfigError(f"{name} must be a finite number, got {value}")
        for v in value if isinstance(value, tuple) else (value,):
            if isinstance(v, int) and not -_INT_LIMIT < v < _INT_LIMIT:
                raise ConfigError(f"{name} must be between -2**31 and 2**31, got {_show(v)}")
    for name, choices in _CHOICES.items():
        if getattr(cfg, name) not in choices:
            raise ConfigError(f"{name}={getattr(cfg, name)!r} is not one of {', '.join(choices)}")
    for name in _POSITIVE:
        if not getattr(cfg, name) > 0:
            raise ConfigError(f"{name} must be > 0, got {getattr(cfg, name)}")
    for name in _NON_NEGATIVE:
        if not getattr(cfg, name) >= 0:
            raise ConfigError(f"{name} must be >= 0, got {getattr(cfg, name)}")
    if not 0.0 <= cfg.gamma < 1.0:
        raise ConfigError(f"gamma must be in [0, 1), got {cfg.gamma}")
    if not 0.0 <= cfg.retrace_lambda <= 1.0:
        raise ConfigError(f"retrace_lambda must be in [0, 1], got {cfg.retrace_lambda}")
    if not 0.0 < cfg.tau <= 1.0:
        raise ConfigError(f"tau must be in (0, 1], got {cfg.tau}")
    if not -5.0 < cfg.embedding_log_std_max <= 2.0:  # embeddings.LOG_STD_MIN, LOG_STD_MAX (config.py imports no jax)
        raise ConfigError(f"embedding_log_std_max must be in (-5, 2] (the log-std bounds), got {cfg.embedding_log_std_max}")
    for name, lr in (("alpha3", cfg.lr_alpha3), ("alpha1", cfg.lr_alpha1)):
        if lr > 0 and not ALPHA_RANGE[0] <= getattr(cfg, name) <= ALPHA_RANGE[1]:
            raise ConfigError(f"lr_{name} > 0 tunes {name} from its start value, which must be in "
                              f"[{ALPHA_RANGE[0]:g}, {ALPHA_RANGE[1]:g}], got {name}={getattr(cfg, name)}")
    if cfg.lr_alpha1 > 0 and cfg.embedding not in ("gaussian", "bernoulli"):
        raise ConfigError(f"lr_alpha1 > 0 tunes the entropy weight of p(z|t); embedding={cfg.embedding} has none")
    if cfg.lr_alpha1 > 0 and cfg.embedding == "bernoulli" and not cfg.target_embedding_entropy < _BERNOULLI_MAX_ENTROPY:
        raise ConfigError(f"target_embedding_entropy={cfg.target_embedding_entropy} nats a bit is out of a Bernoulli "
                          f"embedding's reach (at most ln 2 = {_BERNOULLI_MAX_ENTROPY:.4f}): α1 would only climb")
    for name in ("policy_hidden", "q_hidden", "inference_hidden"):
        if not getattr(cfg, name) or any(h <= 0 for h in getattr(cfg, name)):
            raise ConfigError(f"{name} must be a non-empty list of positive sizes, got {list(getattr(cfg, name))}")
    window = cfg.seq_len + 1 + cfg.history
    if cfg.replay_capacity // cfg.num_envs < window:
        raise ConfigError(
            f"replay_capacity={cfg.replay_capacity} holds {cfg.replay_capacity // cfg.num_envs} steps per env "
            f"(num_envs={cfg.num_envs}), fewer than seq_len+1+history={window}"
        )


def _coerce(name: str, value: Any) -> Any:
    """Check (and for strings from the command line, parse) one value against its field type."""
    hint = _HINTS[name]
    if isinstance(value, str) and hint is not str:
        try:
            value = yaml.safe_load(value)  # "1e-4" -> float, "[64, 64]" -> list, "true" -> bool
        except (yaml.YAMLError, RecursionError, ValueError) as e:  # ValueError: an integer of > 4300 digits
            raise ConfigError(f"{name}: cannot parse {_show(value)}") from e
        if hint is float and isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                pass
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name} must be true or false, got {_show(value)}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name} must be an integer, got {_show(value)}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{name} must be a number, got {_show(value)}")
        try:
            return float(value)
        except OverflowError as e:  # an integer beyond the float range
            raise ConfigError(f"{name} must be a finite number, got {_show(value)}") from e
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name} must be a string, got {_show(value)}")
        return value
    # tuple[int, ...]
    if not isinstance(value, (list, tuple)) or any(isinstance(v, bool) or not isinstance(v, int) for v in value):
        raise ConfigError(f"{name} must be a list of integers, got {_show(value)}")
    return tuple(value)


def _check_key(name: str) -> None:
    if name not in FIELDS:
        close = difflib.get_close_matches(name, FIELDS, n=1)
        hint = f"; did you mean {close[0]!r}?" if close else ""
        raise ConfigError(f"unknown config key {name!r}{hint}")


def from_dict(values: dict[str, Any], base: Config | None = None) -> Config:
    """A Config from `base` (default: defaults) with `values` checked and applied."""
    if not isinstance(values, dict):
        raise ConfigError(f"config must be a mapping of keys to values, got {type(values).__name__}")
    changes = {}
    for name, value in values.items():
        if not isinstance(name, str):
            raise ConfigError(f"config keys must be strings, got {_show(name)}")
        _check_key(name)
        changes[name] = _coerce(name, value)
    try:
        return dataclasses.replace(base or Config(), **changes)
    except TypeError as e:  # pragma: no cover - defensive
        raise ConfigError(str(e)) from e


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["alpha2=1e-4", "seed=3"]`` -> raw dict (values coerced by `from_dict`)."""
    out = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not key=value")
        key, value = item.split("=", 1)
        key = key.strip()
        _check_key(key)
        out[key] = value
    return out


def read_file(path: str | Path) -> dict[str, Any]:
    """Read an experiment file as plain data (YAML safe loader or TOML)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"experiment file not found: {path}")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"cannot read experiment file {path}: {e}") from e
    if path.suffix not in (".toml", ".yaml", ".yml"):
        raise ConfigError(f"experiment file {path} must end in .yaml, .yml or .toml")
    try:
        data = tomllib.loads(text) if path.suffix == ".toml" else yaml.safe_load(text)
    except (yaml.YAMLError, ValueError) as e:  # TOMLDecodeError is a ValueError; so is an integer of > 4300 digits
        first = (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise ConfigError(f"cannot parse {path}: {first}") from e
    except RecursionError as e:
        raise ConfigError(f"cannot parse {path}: nested too deeply") from e
    return {} if data is None else data


def load(path: str | Path | None = None, overrides: list[str] | None = None, base: dict | None = None) -> Config:
    """Defaults ← `base` ← experiment file ← key=value overrides."""
    cfg = from_dict(base or {})
    if path is not None:
        cfg = from_dict(read_file(path), cfg)
    if overrides:
        cfg = from_dict(parse_overrides(overrides), cfg)
    return cfg
