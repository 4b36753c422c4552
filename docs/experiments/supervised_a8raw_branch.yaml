seed: 0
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
  norm: rms
data:
  min_agents: 4
  max_agents: 12
  min_areas: 20
  max_areas: 150
  areas_multiple_of_agents: true
  fixed_agent_starts: false
  swath: 0.01
  return_to_start: mixed
  homes: starts
  size_buckets: 4
optim:
  learning_rate: 0.0003
  grad_clip_norm: 1.0
  schedule: constant
  final_lr_fraction: 0.1
  mode_lr_scale: 1.0
train:
  algorithm: supervised
  epochs: 1000
  instances_per_epoch: 2048
  batch_size: 32
  remat: false
  progress_updates: 0
  init_from: ''
reinforce:
  baseline: rollout
  num_samples: 8
  symmetries: 1
  ema_decay: 0.8
  significance: 0.05
  baseline_eval_size: 512
  mode_weight: 0.0
ppo:
  clip_eps: 0.2
  update_epochs: 3
  num_minibatches: 4
  baseline: shared
  num_samples: 8
self_improve:
  num_samples: 16
  temperature: 1.0
  include_greedy: true
  refine_rounds: 0
  augmentations: 0
  rl_weight: 0.0
supervised:
  views: 1
  loss: cross_entropy
labels:
  dir: data/labels_a8raw
  teacher: augment:8+raw
  teacher_model: ''
  shards: 320
  shard_size: 64
  seed: 0
  pad_areas: 50
  workers: 1
expert:
  every: 0
  shards: 4
  teacher: greedy+refine:10/16
eval:
  val_size: 256
  val_agents: 8
  val_areas: 72
  val_seed: 777
checkpoint:
  keep_last: 2
