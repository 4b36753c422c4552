# REINFORCE on the makespan objective (env.objective_cost: the makespan plus
# 0.01 x the total), fine-tuned from the shipped sum model with the time
# features added (they start at zero, so epoch 0 is the shipped model);
# validation is the greedy objective cost on 256 (8, 72) maps under "makespan".
# On the project's CPU it did not beat the shipped model in 35 minutes
# (docs/experiments.md#the-makespan-objective): a run for an accelerator.
seed: 5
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
  learning_rate: 5.0e-05
  grad_clip_norm: 1.0
  schedule: cosine
  final_lr_fraction: 0.1
  mode_lr_scale: 10.0
train:
  algorithm: reinforce
  epochs: 90
  instances_per_epoch: 1280
  batch_size: 32
  progress_updates: 4
  init_from: armata_jax/models/armata_cpu_mixed
reinforce:
  baseline: shared
  num_samples: 8
  mode_weight: 10.0
eval:
  val_size: 256
  val_agents: 8
  val_areas: 72
  val_seed: 777
checkpoint:
  keep_last: 2
