# For a GPU: the paper's model size (d = 128, 3 layers, 8 heads, k = 20) and
# sizes (m in 5..10, n a multiple of m in [35, 100]), with this project's
# additions that paid on the CPU: no agents encoder but
# model.dynamic_features (what it sees of the other agents, at a fraction of the
# agents encoder's cost), model.mode_context, REINFORCE with a shared baseline
# over 16 samples drawn from 8 symmetric views (Sym-NCO), 4 size buckets, and
# the paper's 100 epochs of 128,000 maps at batch 128. Not yet run on a GPU.
seed: 0
model: {d: 128, layers: 3, heads: 8, d_corner: 128, d_pattern: 128, k: 20, agents_encoder: false,
        mode_context: true, dynamic_features: true}
data: {min_agents: 5, max_agents: 10, min_areas: 35, max_areas: 100, areas_multiple_of_agents: true, size_buckets: 4}
train: {algorithm: reinforce, epochs: 100, instances_per_epoch: 128000, batch_size: 128, progress_updates: 20}
reinforce: {baseline: shared, num_samples: 16, symmetries: 8}
optim: {learning_rate: 1.0e-4, grad_clip_norm: 1.0, schedule: cosine, final_lr_fraction: 0.1}
eval: {val_size: 1280, val_agents: 8, val_areas: 72}
