# Self-improvement on the makespan objective (docs/experiments.md): each map's label is the best of
# the policy's greedy and 8 samples (T = 0.3), refined for 10 rounds under
# "makespan"; the policy imitates it (and one random view of it). From the
# shipped sum model with the time features added (they start at zero).
# Validation as configs/makespan.yaml: the greedy objective cost on 256 (8, 72) maps.
seed: 6
model:
  d: 64
  layers: 2
  heads: 4
  d_corner: 64
  d_pattern: 64
  clip: 10.0
  graph: knn
  k: 10
  aggregation: sum
  gate_norm: true
  agents_encoder: false
  bn_momentum: 0.9
  bn_eps: 1.0e-05
  mode_context: true
  dynamic_features: true
  norm: batch
  time_features: true
data:
  min_agents: 4
  max_agents: 12
  min_areas: 20
  max_areas: 150
  areas_multiple_of_agents: true
  return_to_start: mixed
  homes: starts
  size_buckets: 4
  objective: makespan
optim:
  learning_rate: 3.0e-05
  grad_clip_norm: 1.0
  schedule: constant
  final_lr_fraction: 0.1
  mode_lr_scale: 10.0
train:
  algorithm: self_improve
  epochs: 90
  instances_per_epoch: 1280
  batch_size: 32
  progress_updates: 4
  init_from: armata_jax/models/armata_cpu_mixed
reinforce:
  baseline: shared
  num_samples: 8
self_improve:
  num_samples: 8
  temperature: 0.3
  include_greedy: true
  refine_rounds: 10
  augmentations: 1
  rl_weight: 0.0
eval:
  val_size: 256
  val_agents: 8
  val_areas: 72
  val_seed: 777
checkpoint:
  keep_last: 2
