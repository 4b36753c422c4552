# Supervised fine-tuning of the shipped model on the label store of
# configs/supervised.yaml (make it first; see there). Batch norm stays in eval
# mode: the shipped running averages normalise and are not updated.
#   python train.py --config configs/supervised_finetune.yaml
seed: 0
model: {d: 64, layers: 2, heads: 4, d_corner: 64, d_pattern: 64, graph: knn, k: 10, agents_encoder: false,
        gate_norm: true, mode_context: true, dynamic_features: true}
data: {min_agents: 4, max_agents: 12, min_areas: 20, max_areas: 150, return_to_start: mixed,
       size_buckets: 4}
labels: {dir: data/labels, teacher: "augment:8+refine:10", shards: 2000, shard_size: 64, seed: 0}
train: {algorithm: supervised, epochs: 120, instances_per_epoch: 2048, batch_size: 32, progress_updates: 0,
        init_from: armata_jax/models/armata_cpu_mixed}
supervised: {views: 1}
optim: {learning_rate: 1.0e-5, schedule: constant}
eval: {val_size: 256, val_agents: 8, val_areas: 72, val_seed: 777}
checkpoint: {keep_last: 2}
