# For an accelerator: supervised training from scratch of a model that
# re-encodes what is left before every decision, the heavy decoder of LEHD and
# BQ-NCO (model.step_layers: 2 transformer layers over the free areas and the
# agents; docs/model.md), on configs/supervised.yaml's label store (the
# descent's plans, 0.78% above PyVRP at 2 s). Such labels are out of the
# shipped decoder's reach (its students plateau 2.5% behind the shipped
# model, docs/experiments.md); whether a decoder that sees the remaining
# problem reaches them is what this run measures. On a CPU core the step
# encoder trains 20-50 times slower than the shipped decoder with one layer,
# 35-55 with two (benchmarks/bench_per_decision.py), too slow to tell there.
#   python train.py --config configs/supervised.yaml --labels-unpack results/labels/store
#   python train.py --config configs/supervised_step.yaml
seed: 0
model: {d: 64, layers: 2, heads: 4, d_corner: 64, d_pattern: 64, graph: knn, k: 10, agents_encoder: false,
        gate_norm: true, mode_context: true, dynamic_features: true, free_features: true, norm: layer,
        step_layers: 2}
data: {min_agents: 4, max_agents: 12, min_areas: 20, max_areas: 150, return_to_start: mixed,
       size_buckets: 4}
labels: {dir: data/labels, teacher: "augment:8+refine:10", shards: 2000, shard_size: 64, seed: 0}
# remat: without it the scorer keeps every decision's attention at once, more
# than 13 GB for a batch of 150-area maps.
train: {algorithm: supervised, epochs: 200, instances_per_epoch: 8192, batch_size: 64, progress_updates: 0,
        remat: true}
supervised: {views: 1}
optim: {learning_rate: 3.0e-4, schedule: cosine, final_lr_fraction: 0.1}
eval: {val_size: 256, val_agents: 8, val_areas: 72, val_seed: 777}
checkpoint: {keep_last: 2}
