# Makes a label store of plans the project's own search makes, and trains a
# model from scratch on it (armata_jax/train/labels.py, train/supervised.py).
# First the labels (or unpack the store this repository carries,
# --labels-unpack results/labels/store), then the run:
#   python train.py --config configs/supervised.yaml --labels-only [--set labels.workers=2]
#   python train.py --config configs/supervised.yaml
# The data section is the shipped model's training distribution; the teacher
# is the shipped model with augment:8 and a descent of 10 rounds per map: a
# fixed amount of work, so the labels are the same however busy the machine
# (a time budget, augment:8+refine@0.05, is not). It is 0.78% above PyVRP at
# 2 s for 0.058 core-s per map; kicks of iterated local search (+refine:10/K)
# buy 0.44% more at 4x the cost, 0.91% at 13x (docs/experiments.md).
# The model is the shipped size with layer norm: no batch statistics.
seed: 0
model: {d: 64, layers: 2, heads: 4, d_corner: 64, d_pattern: 64, graph: knn, k: 10, agents_encoder: false,
        gate_norm: true, mode_context: true, dynamic_features: true, norm: layer}
data: {min_agents: 4, max_agents: 12, min_areas: 20, max_areas: 150, return_to_start: mixed,
       size_buckets: 4}
labels: {dir: data/labels, teacher: "augment:8+refine:10", shards: 2000, shard_size: 64, seed: 0}
train: {algorithm: supervised, epochs: 120, instances_per_epoch: 2048, batch_size: 32, progress_updates: 0}
supervised: {views: 1}
optim: {learning_rate: 5.0e-4, schedule: cosine, final_lr_fraction: 0.1}
eval: {val_size: 256, val_agents: 8, val_areas: 72, val_seed: 777}
checkpoint: {keep_last: 2}
