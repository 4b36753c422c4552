"""Training speed on this machine: samples/s of the epoch program.

    python benchmarks/bench_train.py [--sizes 5x40,10x100] [--batches 2] [--parts speed,padding,buckets,algorithms]

For each size, the paper's setup (d = 128, 3 layers, 8 heads, agents encoder,
REINFORCE with the greedy-rollout baseline, batch 128, Adam 1e-4) with every
batch of that one size; then the shipped ``configs/cpu.yaml``; then one (5, 40)
batch unpadded and padded to the paper's largest size (10, 100): the cost of
training all sizes in one program; then ``configs/cpu_wide.yaml``'s epoch
program with its 4 size buckets against the same with every batch padded to
(12, 150) (``data.size_buckets: 1``), on the same number of batches; then
(``algorithms``) one update of each training algorithm with the
``configs/cpu_dynamic.yaml`` model on 32 (8, 72) maps, split into its parts
(the parts are timed alone, so they need not add up to the update). Prints compile time, training samples/s, and
achieved GFLOP/s against a 4096 x 4096 float32 matmul measured in the same run.

FLOPs: the model's matrix-product FLOPs of one solution (counted from the
architecture, ``_common.model_flops``, at the batch's largest size), times 3
per sampled solution (a forward and a backward pass of about twice its cost),
plus one forward for the greedy rollout of the rollout baseline: the same
count whatever the implementation does, so the rate compares implementations.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import matmul_gflops, model_flops, timed  # noqa: E402

from armata_jax import generator  # noqa: E402
from armata_jax.problem import pad_instance  # noqa: E402
from armata_jax.train import algorithms, config as config_lib, loop  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def measure(cfg: config_lib.Config, label: str, peak: float, flop_m: int, flop_n: int) -> None:
    mesh = loop.make_mesh()
    ts = loop.init_train_state(cfg, algorithms.make_optimizer(cfg))
    run = timed(loop.make_train_epoch(cfg, mesh), ts, warmup=1)
    compile_s, seconds, (_, _, finite) = run.compile_seconds, run.seconds, run.result
    instances = cfg.train.instances_per_epoch
    shared = cfg.reinforce.baseline == "shared"
    k = cfg.reinforce.num_samples if shared else 1
    fwd = sum(model_flops(cfg.model, flop_m, flop_n))
    flops_per_instance = fwd * (3 * k if shared else 4)
    gflops = flops_per_instance * instances / seconds / 1e9
    print(f"| {label} | {compile_s:.1f} | {instances / seconds:.1f} | {instances * k / seconds:.1f} | "
          f"{flops_per_instance / 1e9:.2f} | {gflops:.1f} | {100 * gflops / peak:.0f}% |", flush=True)
    assert bool(finite)


def padding_cost(m: int, n: int, max_m: int, max_n: int) -> None:
    """Seconds per training batch of (m, n) instances, unpadded and padded."""
    cfg = paper(m, n, 1)
    optimizer = algorithms.make_optimizer(cfg)
    ts = loop.init_train_state(cfg, optimizer)
    batch = generator.generate_batch(jax.random.PRNGKey(0), m, n, cfg.train.batch_size)
    step = jax.jit(lambda ts, i, k: algorithms.reinforce_step(cfg, cfg.model, optimizer, ts, i, k)[1])
    for label, insts in (("unpadded", batch), (f"padded to ({max_m}, {max_n})", pad_instance(batch, max_n, max_m))):
        seconds = timed(step, ts, insts, jax.random.PRNGKey(2)).seconds
        print(f"| paper, one batch of ({m}, {n}), {label} | {seconds:.1f} s |", flush=True)


def bucket_cost(batches: int) -> None:
    """Instances/s of cpu_wide.yaml's epoch, bucketed and padded to the largest size."""
    wide = config_lib.load(ROOT / "configs" / "cpu_wide.yaml")
    mesh = loop.make_mesh()
    for buckets in (wide.data.size_buckets, 1):
        cfg = dataclasses.replace(
            wide,
            data=dataclasses.replace(wide.data, size_buckets=buckets),
            train=dataclasses.replace(wide.train, init_from="", progress_updates=0,
                                      instances_per_epoch=batches * wide.train.batch_size),
        )
        ts = loop.init_train_state(cfg, algorithms.make_optimizer(cfg))
        run = timed(loop.make_train_epoch(cfg, mesh), ts, warmup=1)
        compile_s, seconds = run.compile_seconds, run.seconds
        label = f"{buckets} size buckets" if buckets > 1 else f"padded to ({wide.data.max_agents}, {wide.data.max_areas})"
        print(f"| configs/cpu_wide.yaml, {label} | {compile_s:.1f} | "
              f"{cfg.train.instances_per_epoch / seconds:.1f} |", flush=True)


ALGORITHMS = {
    "REINFORCE, shared baseline over 8, without dynamic features (the stage-2 model)": ["model.dynamic_features=false"],
    "REINFORCE, shared baseline over 8": [],
    "REINFORCE, Sym-NCO (16 samples from 8 views)": ["reinforce.num_samples=16", "reinforce.symmetries=8"],
    "PPO (3 epochs x 4 minibatches)": ["train.algorithm=ppo"],
    "self-improve (greedy + 16 samples)": ["train.algorithm=self_improve", "self_improve.num_samples=16"],
    "self-improve + 2 refine rounds": ["train.algorithm=self_improve", "self_improve.num_samples=16",
                                       "self_improve.refine_rounds=2"],
}


def algorithm_cost(m: int = 8, n: int = 72) -> None:
    """One update of each algorithm on a batch of 32 (m, n) maps with the
    configs/cpu_dynamic.yaml model, and where its time goes."""
    from armata_jax import decoding, refine

    for label, sets in ALGORITHMS.items():
        cfg = config_lib.load(ROOT / "configs" / "cpu_dynamic.yaml", ["train.init_from=''"] + sets)
        optimizer = algorithms.make_optimizer(cfg)
        ts = loop.init_train_state(cfg, optimizer)
        batch = generator.generate_batch(jax.random.PRNGKey(0), m, n, cfg.train.batch_size)
        fn = {"reinforce": algorithms.reinforce_step, "ppo": algorithms.ppo_step,
              "self_improve": algorithms.self_improve_step}[cfg.train.algorithm]
        step = jax.jit(lambda ts, i, k: fn(cfg, cfg.model, optimizer, ts, i, k)[1])
        total = timed(step, ts, batch, jax.random.PRNGKey(1)).seconds
        k = algorithms._num_samples(cfg)
        views, per_view = algorithms.sampling_views(cfg, batch)
        sample = jax.jit(lambda v, i: decoding.rollout(v, cfg.model, i, jax.random.PRNGKey(2), train=True,
                                                       update_stats=True, samples=per_view).solution)
        run = timed(sample, ts.variables, views)
        sols, parts = run.result, [f"sampling {1e3 * run.seconds:.0f} ms"]
        if cfg.train.algorithm == "self_improve":
            greedy = jax.jit(lambda v, i: decoding.greedy(v, cfg.model, i).solution)
            run = timed(greedy, ts.variables, batch)
            labels = run.result
            parts.append(f"greedy {1e3 * run.seconds:.0f} ms")
            if cfg.self_improve.refine_rounds:
                rl = algorithms._route_length_bound(cfg, batch)
                improve = jax.jit(lambda i, s: refine.refine(i, s, cfg.self_improve.refine_rounds, route_len=rl))
                parts.append(f"refine {1e3 * timed(improve, batch, labels).seconds:.0f} ms")
            views, sols, per_view = batch, labels, 1
        grad = jax.jit(lambda v, i, s: jax.grad(lambda p: decoding.score(
            {"params": p, "batch_stats": v["batch_stats"]}, cfg.model, i, s, train=True,
            samples=per_view).logp.sum())(v["params"]))
        parts.append(f"one scoring pass + gradient {1e3 * timed(grad, ts.variables, views, sols).seconds:.0f} ms")
        maps = cfg.train.batch_size
        print(f"| {label} | {1e3 * total:.0f} | {maps / total:.1f} | {maps * k / total:.0f} | {'; '.join(parts)} |",
              flush=True)


def paper(m: int, n: int, batches: int) -> config_lib.Config:
    cfg = config_lib.load(ROOT / "configs" / "paper.yaml")
    data = dataclasses.replace(cfg.data, min_agents=m, max_agents=m, min_areas=n, max_areas=n)
    train = dataclasses.replace(cfg.train, instances_per_epoch=batches * cfg.train.batch_size, progress_updates=0)
    return dataclasses.replace(cfg, data=data, train=train)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="5x40,10x100")
    parser.add_argument("--batches", type=int, default=2, help="batches per timed epoch")
    parser.add_argument("--parts", default="speed,padding,buckets", help="which tables to print")
    args = parser.parse_args()
    parts = set(args.parts.split(","))
    print(f"# jax {jax.__version__}, {jax.devices()[0].platform}, {os.cpu_count()} CPUs, "
          f"load avg {os.getloadavg()[0]:.2f}")
    peak = matmul_gflops()
    print(f"# float32 4096x4096 matmul: {peak:.1f} GFLOP/s")
    if "speed" in parts:
        print()
        print("| setup | compile (s) | instances / s | solutions / s | GFLOP / instance | GFLOP/s | % of matmul |")
        print("|---|---:|---:|---:|---:|---:|---:|")
        for size in args.sizes.split(","):
            m, n = (int(x) for x in size.split("x"))
            measure(paper(m, n, args.batches), f"paper, ({m}, {n})", peak, m, n)
        cpu = config_lib.load(ROOT / "configs" / "cpu.yaml")
        cpu = dataclasses.replace(cpu, train=dataclasses.replace(
            cpu.train, instances_per_epoch=args.batches * cpu.train.batch_size, progress_updates=0))
        measure(cpu, "configs/cpu.yaml (mixed sizes, padded to (8, 64))", peak, 8, 64)
    if "padding" in parts:
        print()
        print("| padding cost | time |")
        print("|---|---:|")
        padding_cost(5, 40, 10, 100)
    if "algorithms" in parts:
        print()
        print("| one update, 32 (8, 72) maps, configs/cpu_dynamic.yaml model | ms | maps / s | solutions / s | where the time goes |")
        print("|---|---:|---:|---:|---|")
        algorithm_cost()
    if "buckets" in parts:
        print()
        print("| mixed sizes, 8 batches of 32 | compile (s) | instances / s |")
        print("|---|---:|---:|")
        bucket_cost(8)


if __name__ == "__main__":
    main()
