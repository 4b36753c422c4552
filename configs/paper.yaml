# The paper's setup: 100 epochs of 128,000 generated instances, batch 128, Adam 1e-4,
# 3 encoder layers, d = 128, 8 heads; m ~ U{5..10}, n a multiple of m in [35, 100],
# every batch of one size (padded to (10, 100) so one program serves all sizes).
seed: 0
model: {d: 128, layers: 3, heads: 8, d_corner: 128, d_pattern: 128, clip: 10.0}
data: {min_agents: 5, max_agents: 10, min_areas: 35, max_areas: 100, areas_multiple_of_agents: true}
train: {algorithm: reinforce, epochs: 100, instances_per_epoch: 128000, batch_size: 128}
reinforce: {baseline: rollout}
optim: {learning_rate: 1.0e-4, grad_clip_norm: 1.0}
eval: {val_size: 1280, val_agents: 8, val_areas: 72}
