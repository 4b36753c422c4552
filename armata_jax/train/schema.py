"""The training configuration's schema: one frozen dataclass per section.

Plain data with defaults and no behaviour, so that any module can import it
(``train/data.py`` reads :class:`DataSection`) without importing the loader.
Loading from YAML, ``--set`` overrides and validation live in
:mod:`armata_jax.train.config`, which re-exports these names.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from armata_jax.nn.model import ModelConfig

__all__ = [
    "CheckpointSection", "Config", "DataSection", "EvalSection", "ExpertSection", "LabelsSection",
    "ModelConfig",
    "OptimSection", "PPOSection", "ReinforceSection", "SelfImproveSection", "SupervisedSection",
    "TrainSection",
]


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
    # "starts" (homes at the starts), "apart" (homes drawn as the starts are)
    # or "mixed" (each instance draws which, half and half).
    homes: str = "starts"
    # Split the sizes by n into this many groups of about equal probability, each
    # padded only to its own largest size (1: pad every batch to the largest).
    size_buckets: int = 1
    # What the maps ask to minimise (PROBLEM.md's Objective): "sum" or "makespan";
    # under "makespan" the policy learns from env.objective_cost.
    objective: str = "sum"


@dataclass(frozen=True)
class OptimSection:
    learning_rate: float = 1e-4
    grad_clip_norm: float = 1.0
    # "constant", or "cosine": decay to final_lr_fraction * learning_rate over the run.
    schedule: str = "constant"
    final_lr_fraction: float = 0.1
    # Learning rate of the mode networks (Networks II and III), as a multiple
    # of learning_rate: their signal (reinforce.mode_weight) is small next to
    # the area policy's, which tolerates no larger step.
    mode_lr_scale: float = 1.0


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
    # Weight of the expected mode regret of the sampled decisions (0: off): the
    # extra length each corner/pattern costs there, given the best later modes.
    mode_weight: float = 0.0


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
class SupervisedSection:
    """Imitate a label store (``train.algorithm: supervised``)."""

    # Random views (a symmetry of the square and a renumbering of the agents)
    # each label of a batch is trained on.
    views: int = 1
    # "cross_entropy": every decision of a label; "differs": only the decisions
    # where the label is not what the policy would choose greedily in that
    # state (the others' gradient would only sharpen a choice already made).
    loss: str = "cross_entropy"


@dataclass(frozen=True)
class ExpertSection:
    """Expert iteration on the label store (``train.algorithm: supervised``):
    every ``every`` epochs (0: never) the current policy solves ``shards``
    shards with ``teacher`` (its decoding, then the search), each map keeping
    the cheaper of its stored label and the new plan."""

    every: int = 0
    shards: int = 4
    teacher: str = "greedy+refine:10/16"


@dataclass(frozen=True)
class LabelsSection:
    """The label store (``armata_jax.train.labels``): made by ``train.py
    --labels-only``, read by ``train.algorithm: supervised``."""

    dir: str = "data/labels"
    # A model strategy (decoded by teacher_model) or "pyvrp:S"; a fixed amount of
    # search (+refine:R or +refine:R/K), not a time budget, makes labels
    # independent of the load.
    teacher: str = "augment:8+refine:10"
    teacher_model: str = ""  # a saved model directory; "": the shipped model
    shards: int = 100
    shard_size: int = 64  # maps per shard, all of one (m, n)
    seed: int = 0
    # The teacher solves n rounded up to a multiple of this (fewer programs to compile).
    pad_areas: int = 30
    workers: int = 1  # worker processes, each on its own core


@dataclass(frozen=True)
class TrainSection:
    algorithm: str = "reinforce"  # or "ppo", "self_improve", "supervised"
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
    supervised: SupervisedSection = field(default_factory=SupervisedSection)
    labels: LabelsSection = field(default_factory=LabelsSection)
    expert: ExpertSection = field(default_factory=ExpertSection)
    eval: EvalSection = field(default_factory=EvalSection)
    checkpoint: CheckpointSection = field(default_factory=CheckpointSection)
