# Fine-tunes a configs/cpu.yaml model on the test sets' size range, m in 4..12
# and n a multiple of m in [20, 150], and adds model.mode_context (a context
# for the corner and pattern choices, docs/training.md#why-mode_context).
# Sizes run in 4 buckets of about equal probability, each padded only to its
# own largest size (about half the cost of padding every batch to (12, 150));
# the learning rate decays (cosine) to a tenth. Start it from your cpu.yaml
# run: --set train.init_from=runs/cpu/best_model.
seed: 1
model: {d: 64, layers: 2, heads: 4, d_corner: 64, d_pattern: 64, k: 10, agents_encoder: false, mode_context: true}
data: {min_agents: 4, max_agents: 12, min_areas: 20, max_areas: 150, areas_multiple_of_agents: true, size_buckets: 4}
train: {algorithm: reinforce, epochs: 32, instances_per_epoch: 1280, batch_size: 32, progress_updates: 4,
        # By default this config's own result, kept as a test fixture; a run
        # from a cpu.yaml model: --set train.init_from=runs/cpu/best_model.
        init_from: tests/data/models/armata_cpu}
reinforce: {baseline: shared, num_samples: 8}
optim: {learning_rate: 3.0e-4, grad_clip_norm: 1.0, schedule: cosine, final_lr_fraction: 0.1}
eval: {val_size: 256, val_agents: 8, val_areas: 72}
checkpoint: {keep_last: 2}
