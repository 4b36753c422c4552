# A model from scratch on a CPU: trains a useful model on a 2-core CPU in about
# an hour; configs/cpu_wide.yaml then widens its sizes.
# Smaller than the paper: d = 64, 2 layers, and the agents encoder off (the
# paper's ablation), which makes a training step about 3x cheaper on a CPU
# (benchmarks/bench_train.py); sizes m in 4..8, n a multiple of m in [20, 64].
# The POMO-style shared baseline over 8 samples needs no extra greedy rollout.
seed: 0
model: {d: 64, layers: 2, heads: 4, d_corner: 64, d_pattern: 64, k: 10, agents_encoder: false}
data: {min_agents: 4, max_agents: 8, min_areas: 20, max_areas: 64, areas_multiple_of_agents: true}
train: {algorithm: reinforce, epochs: 30, instances_per_epoch: 1280, batch_size: 32, progress_updates: 4}
reinforce: {baseline: shared, num_samples: 8}
optim: {learning_rate: 5.0e-4, grad_clip_norm: 1.0}
eval: {val_size: 256, val_agents: 8, val_areas: 72}
checkpoint: {keep_last: 2}
