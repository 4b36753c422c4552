# A run of a minute or two on a CPU: for trying things out and for tests.
seed: 0
model: {d: 32, layers: 2, heads: 4, d_corner: 32, d_pattern: 32, k: 8}
data: {min_agents: 2, max_agents: 3, min_areas: 6, max_areas: 12}
train: {algorithm: reinforce, epochs: 3, instances_per_epoch: 512, batch_size: 32, progress_updates: 4}
reinforce: {baseline: shared, num_samples: 4}
optim: {learning_rate: 1.0e-3}
eval: {val_size: 64, val_agents: 3, val_areas: 9}
