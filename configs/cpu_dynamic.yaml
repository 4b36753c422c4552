# Adds model.dynamic_features to a configs/cpu_wide.yaml model (by default
# tests/data/models/armata_cpu): at every decision Network I sees where each
# area lies against the moving agent and the nearest other agent (positions
# and homes). Their weights start at zero, so the run starts from exactly the
# parent's policy. REINFORCE, shared baseline over 8 samples, a constant
# learning rate: the recipe that won the equal-time comparison in
# docs/experiments.md. Sizes as cpu_wide.yaml (m in 4..12, n a multiple of m
# in [20, 150], 4 buckets). Continue a stopped run with --resume.
seed: 1
model: {d: 64, layers: 2, heads: 4, d_corner: 64, d_pattern: 64, k: 10, agents_encoder: false,
        mode_context: true, dynamic_features: true}
data: {min_agents: 4, max_agents: 12, min_areas: 20, max_areas: 150, areas_multiple_of_agents: true, size_buckets: 4}
train: {algorithm: reinforce, epochs: 400, instances_per_epoch: 1280, batch_size: 32, progress_updates: 4,
        init_from: tests/data/models/armata_cpu}
reinforce: {baseline: shared, num_samples: 8}
optim: {learning_rate: 1.0e-4, grad_clip_norm: 1.0, schedule: constant}
eval: {val_size: 256, val_agents: 8, val_areas: 72}
checkpoint: {keep_last: 2}
