"""Typed, validated training configuration, loaded from YAML.

A config file is a nested mapping whose sections mirror the dataclasses of
:mod:`armata_jax.train.schema` (re-exported here, so ``config.Config`` and
``from armata_jax.train.config import Config`` keep working).
Unknown keys and mistyped values are errors that name the key; ``--set
a.b=value`` overrides are parsed as YAML scalars and checked the same way.
"""

from __future__ import annotations

import dataclasses
import json
import typing
from pathlib import Path
from typing import Any

import yaml

from armata_jax.train import data as data_lib
from armata_jax.train.schema import (  # noqa: F401  (re-exported)
    CheckpointSection,
    Config,
    DataSection,
    EvalSection,
    ExpertSection,
    LabelsSection,
    ModelConfig,
    OptimSection,
    PPOSection,
    ReinforceSection,
    SelfImproveSection,
    SupervisedSection,
    TrainSection,
)


class ConfigError(ValueError):
    """A config that does not fit the schema; the message names the key."""


_CHOICES = {
    "data.return_to_start": ("true", "false", "mixed"),
    "data.homes": ("starts", "apart", "mixed"),
    "data.objective": ("sum", "makespan"),
    "reinforce.baseline": ("rollout", "shared", "ema"),
    "ppo.baseline": ("rollout", "shared", "ema"),
    "train.algorithm": ("reinforce", "ppo", "self_improve", "supervised"),
    "optim.schedule": ("constant", "cosine"),
    "supervised.loss": ("cross_entropy", "differs"),
}
_POSITIVE = {
    "data.min_agents", "data.min_areas", "data.swath", "data.size_buckets",
    "optim.learning_rate", "optim.grad_clip_norm", "optim.mode_lr_scale",
    "reinforce.num_samples", "reinforce.baseline_eval_size", "reinforce.significance",
    "ppo.clip_eps", "ppo.update_epochs", "ppo.num_minibatches", "ppo.num_samples",
    "self_improve.num_samples", "self_improve.temperature",
    "train.epochs", "train.instances_per_epoch", "train.batch_size",
    "eval.val_size", "eval.val_agents", "eval.val_areas", "checkpoint.keep_last",
    "supervised.views", "expert.shards", "labels.shards", "labels.shard_size", "labels.pad_areas", "labels.workers",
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
    if config.expert.every < 0:
        raise ConfigError("config key 'expert.every' must be >= 0")
    if config.expert.every and t.algorithm != "supervised":
        raise ConfigError("config key 'expert.every' needs train.algorithm: supervised")
    if r.mode_weight < 0:
        raise ConfigError("config key 'reinforce.mode_weight' must be >= 0")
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
