"""Typed, validated training configuration, loaded from YAML.

A config file is a nested mapping whose sections mirror the dataclasses below.
Unknown keys and mistyped values are errors that name the key; ``--set
a.b=value`` overrides are parsed as YAML scalars and checked the same way.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from armata_jax.nn.model import ModelConfig


class ConfigError(ValueError):
    """A config that does not fit the schema; the message names the key."""


@dataclass(frozen=True)
class DataSection:
    """The training distribution: ``m ~ U{agents}``, ``n`` in ``areas``."""

    min_agents: int = 5
    max_agents: int = 10
    min_areas: int = 35
    max_areas: int = 100
    # n a multiple of m (the paper's setting); otherwise n ~ U{min_areas..max_areas}.
    areas_multiple_of_agents: bool = True
    # The paper's ablation: one set of start positions shared by a whole batch.
    fixed_agent_starts: bool = False
    swath: float = 0.01
    # "true", "false" or "mixed" (each instance draws it).
    return_to_start: str = "true"
    # Split the sizes by n into this many groups of about equal probability, each
    # padded only to its own largest size (1: pad every batch to the largest).
    size_buckets: int = 1


@dataclass(frozen=True)
class OptimSection:
    learning_rate: float = 1e-4
    grad_clip_norm: float = 1.0
    # "constant", or "cosine": decay to final_lr_fraction * learning_rate over the run.
    schedule: str = "constant"
    final_lr_fraction: float = 0.1


@dataclass(frozen=True)
class ReinforceSection:
    # "rollout" (Kool et al.), "shared" (POMO: mean over K samples) or "ema".
    baseline: str = "rollout"
    num_samples: int = 8  # K for the shared baseline
    # Sym-NCO: draw a map's K samples from this many symmetric views of it (1 or
    # a divisor of K up to 8; needs the shared baseline).
    symmetries: int = 1
    ema_decay: float = 0.8
    # Rollout baseline: replaced when the policy is better with one-sided p < this.
    significance: float = 0.05
    baseline_eval_size: int = 512


@dataclass(frozen=True)
class PPOSection:
    clip_eps: float = 0.2
    update_epochs: int = 3
    num_minibatches: int = 4
    # Baseline b(s) in the advantage b(s) - L(pi): "rollout", "shared" or "ema".
    baseline: str = "shared"
    num_samples: int = 8


@dataclass(frozen=True)
class SelfImproveSection:
    """Imitate the best of the policy's own candidates (``train.algorithm: self_improve``)."""

    num_samples: int = 16  # sampled candidates per map
    temperature: float = 1.0  # of the sampled candidates
    include_greedy: bool = True  # the greedy solution is a candidate too
    refine_rounds: int = 0  # local-search rounds on the best candidate (0: none)
    # Views of each label trained on besides the label itself, each under a random
    # symmetry of the unit square and a random renumbering of the agents.
    augmentations: int = 0
    rl_weight: float = 0.0  # weight of a REINFORCE loss (shared baseline) on the samples


@dataclass(frozen=True)
class TrainSection:
    algorithm: str = "reinforce"  # or "ppo", "self_improve"
    epochs: int = 100
    instances_per_epoch: int = 128_000
    batch_size: int = 128
    # Recompute decoder activations in the backward pass (less memory, ~1/3 more time).
    remat: bool = False
    # Progress lines per epoch (0: none).
    progress_updates: int = 20
    # Start from this saved model (a best_model/ or models/ directory) instead of
    # fresh parameters: its variables must exist in this config's model with the
    # same shapes; variables it lacks (e.g. model.mode_context's) start fresh. "": fresh.
    init_from: str = ""


@dataclass(frozen=True)
class EvalSection:
    val_size: int = 256
    val_agents: int = 8
    val_areas: int = 72
    val_seed: int = 777


@dataclass(frozen=True)
class CheckpointSection:
    keep_last: int = 3


@dataclass(frozen=True)
class Config:
    seed: int = 0
    model: ModelConfig = field(default_factory=ModelConfig)
    data: DataSection = field(default_factory=DataSection)
    optim: OptimSection = field(default_factory=OptimSection)
    train: TrainSection = field(default_factory=TrainSection)
    reinforce: ReinforceSection = field(default_factory=ReinforceSection)
    ppo: PPOSection = field(default_factory=PPOSection)
    self_improve: SelfImproveSection = field(default_factory=SelfImproveSection)
    eval: EvalSection = field(default_factory=EvalSection)
    checkpoint: CheckpointSection = field(default_factory=CheckpointSection)


_CHOICES = {
    "data.return_to_start": ("true", "false", "mixed"),
    "reinforce.baseline": ("rollout", "shared", "ema"),
    "ppo.baseline": ("rollout", "shared", "ema"),
    "train.algorithm": ("reinforce", "ppo", "self_improve"),
    "optim.schedule": ("constant", "cosine"),
}
_POSITIVE = {
    "data.min_agents", "data.min_areas", "data.swath", "data.size_buckets",
    "optim.learning_rate", "optim.grad_clip_norm",
    "reinforce.num_samples", "reinforce.baseline_eval_size", "reinforce.significance",
    "ppo.clip_eps", "ppo.update_epochs", "ppo.num_minibatches", "ppo.num_samples",
    "self_improve.num_samples", "self_improve.temperature",
    "train.epochs", "train.instances_per_epoch", "train.batch_size",
    "eval.val_size", "eval.val_agents", "eval.val_areas", "checkpoint.keep_last",
}


def _build(cls, raw: Any, prefix: str):
    if not isinstance(raw, dict):
        raise ConfigError(f"{prefix or 'config'}: expected a mapping, got {type(raw).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(raw) - names)
    if unknown:
        where = f"{prefix}." if prefix else ""
        raise ConfigError(f"unknown config key '{where}{unknown[0]}'; known keys: {sorted(names)}")
    kwargs = {}
    for name, value in raw.items():
        key = f"{prefix}.{name}" if prefix else name
        kwargs[name] = _coerce(hints[name], value, key)
    try:
        return cls(**kwargs)
    except ValueError as err:  # ModelConfig checks its own fields
        raise ConfigError(f"config section {prefix!r}: {err}") from None


def _coerce(tp, value, key: str):
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, key)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"config key {key!r} must be true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"config key {key!r} must be an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, str):
            # YAML 1.1 reads "1e-4" (no dot) as a string; users mean the number.
            try:
                value = float(value)
            except ValueError:
                pass
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"config key {key!r} must be a number, got {value!r}")
        return float(value)
    if tp is str:
        if isinstance(value, bool) and key == "data.return_to_start":
            return "true" if value else "false"
        if not isinstance(value, str):
            raise ConfigError(f"config key {key!r} must be a string, got {value!r}")
        return value
    raise TypeError(f"unsupported config type {tp} for {key}")  # a bug in this module


def validate(config: Config) -> Config:
    """Check ranges and choices; returns ``config`` or raises :class:`ConfigError`."""
    flat = to_dict(config)
    for key, choices in _CHOICES.items():
        section, name = key.split(".")
        if flat[section][name] not in choices:
            raise ConfigError(f"config key {key!r} must be one of {list(choices)}, got {flat[section][name]!r}")
    for key in _POSITIVE:
        section, name = key.split(".")
        if not flat[section][name] > 0:
            raise ConfigError(f"config key {key!r} must be positive, got {flat[section][name]!r}")
    d = config.data
    if d.max_agents < d.min_agents:
        raise ConfigError("config key 'data.max_agents' must be >= data.min_agents")
    if d.max_areas < d.min_areas:
        raise ConfigError("config key 'data.max_areas' must be >= data.min_areas")
    if d.areas_multiple_of_agents:
        for m in range(d.min_agents, d.max_agents + 1):
            if not any(n % m == 0 for n in range(d.min_areas, d.max_areas + 1)):
                raise ConfigError(
                    f"config 'data': no multiple of m={m} lies in [{d.min_areas}, {d.max_areas}]"
                )
    t = config.train
    if t.instances_per_epoch % t.batch_size:
        raise ConfigError("config key 'train.instances_per_epoch' must be a multiple of train.batch_size")
    if (t.instances_per_epoch // t.batch_size) % d.size_buckets:
        raise ConfigError(
            "config key 'data.size_buckets' must divide the batches per epoch "
            "(train.instances_per_epoch / train.batch_size)"
        )
    if d.size_buckets > 1:
        from armata_jax.train import data as data_lib  # data imports this module

        try:
            data_lib.size_buckets(d)
        except ValueError as err:
            raise ConfigError(f"config key 'data.size_buckets': {err}") from None
    if not 0.0 <= config.optim.final_lr_fraction <= 1.0:
        raise ConfigError("config key 'optim.final_lr_fraction' must be in [0, 1]")
    if t.algorithm == "ppo" and t.batch_size % config.ppo.num_minibatches:
        raise ConfigError("config key 'train.batch_size' must be a multiple of ppo.num_minibatches")
    r = config.reinforce
    if not 1 <= r.symmetries <= 8:
        raise ConfigError("config key 'reinforce.symmetries' must be in 1..8")
    if r.symmetries > 1 and (r.baseline != "shared" or r.num_samples % r.symmetries):
        raise ConfigError("config key 'reinforce.symmetries' needs reinforce.baseline: shared and "
                          "a reinforce.num_samples that it divides")
    si = config.self_improve
    if si.augmentations < 0:
        raise ConfigError("config key 'self_improve.augmentations' must be >= 0")
    if si.refine_rounds < 0:
        raise ConfigError("config key 'self_improve.refine_rounds' must be >= 0")
    if si.rl_weight < 0:
        raise ConfigError("config key 'self_improve.rl_weight' must be >= 0")
    if si.rl_weight > 0 and si.num_samples < 2:
        raise ConfigError("config key 'self_improve.rl_weight' needs self_improve.num_samples >= 2 "
                          "(the REINFORCE baseline is the mean over a map's samples)")
    if not 0.0 <= config.reinforce.ema_decay < 1.0:
        raise ConfigError("config key 'reinforce.ema_decay' must be in [0, 1)")
    return config


def from_dict(raw: dict) -> Config:
    """Build and validate a :class:`Config` from a nested mapping."""
    return validate(_build(Config, raw or {}, ""))


def to_dict(config: Config) -> dict:
    return dataclasses.asdict(config)


def apply_overrides(raw: dict, overrides: list[str]) -> dict:
    """Apply ``section.key=value`` strings (values parsed as YAML) to a raw mapping."""
    raw = json.loads(json.dumps(raw or {}))
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r} is not of the form key=value")
        dotted, text = item.split("=", 1)
        parts = dotted.strip().split(".")
        node = raw
        for part in parts[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {dotted!r}: {part!r} is not a section")
        node[parts[-1]] = yaml.safe_load(text)
    return raw


def load(path: str | Path, overrides: list[str] = ()) -> Config:
    """Read a YAML config, apply overrides, validate."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {str(path)!r} does not exist")
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as err:
        raise ConfigError(f"config file {str(path)!r} is not valid YAML: {err}") from None
    return from_dict(apply_overrides(raw, list(overrides)))


def save(config: Config, path: str | Path) -> None:
    """Write the resolved config as YAML."""
    Path(path).write_text(yaml.safe_dump(to_dict(config), sort_keys=False))
