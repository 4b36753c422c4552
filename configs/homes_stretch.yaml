# REINFORCE from the shipped model with the shipped model's settings (mode
# regret, mode networks at 10x the learning rate, mixed tours, a cosine
# decay), on maps with homes apart from the starts mixed in (data.homes:
# mixed); validation stays on the paper's maps (homes at the starts). Change
# the data section to fine-tune the shipped model on other maps.
#   python train.py --config configs/homes_stretch.yaml
seed: 3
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
data:
  min_agents: 4
  max_agents: 12
  min_areas: 20
  max_areas: 150
  areas_multiple_of_agents: true
  fixed_agent_starts: false
  swath: 0.01
  return_to_start: mixed
  size_buckets: 4
  homes: mixed
optim:
  learning_rate: 5.0e-05
  grad_clip_norm: 1.0
  schedule: cosine
  final_lr_fraction: 0.1
  mode_lr_scale: 10.0
train:
  algorithm: reinforce
  epochs: 40
  instances_per_epoch: 1280
  batch_size: 32
  remat: false
  progress_updates: 4
  init_from: armata_jax/models/armata_cpu_mixed
reinforce:
  baseline: shared
  num_samples: 8
  symmetries: 1
  ema_decay: 0.8
  significance: 0.05
  baseline_eval_size: 512
  mode_weight: 10.0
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
eval:
  val_size: 256
  val_agents: 8
  val_areas: 72
  val_seed: 777
checkpoint:
  keep_last: 2
