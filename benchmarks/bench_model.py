"""Greedy decoding speed of the paper-size ARMATA model on this machine.

Prints, for batches of (m=8, n=72) instances (the m8_n72 test set): compile
time, seconds per instance after compilation, FLOPs per instance from XLA's
cost analysis, and achieved GFLOP/s next to a large float32 matmul measured in
the same run. XLA's cost analysis counts a loop body once, so FLOPs per
instance are ``encode + n * decode_step``, each program analysed on its own.

    python benchmarks/bench_model.py [--batches 1,128,1280] [--graph knn|full]
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax
import jax.numpy as jnp

from armata_jax import decoding, env, generator, inference
from armata_jax.nn import ModelConfig, init_params, param_count


def flops(compiled) -> float:
    analysis = compiled.cost_analysis()
    if isinstance(analysis, (list, tuple)):  # older jax: one dict per device
        analysis = analysis[0]
    return float(analysis.get("flops", float("nan")))


def best_time(fn, repeats: int) -> float:
    """Best wall time of ``repeats`` calls of an already-compiled ``fn``."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - start)
    return min(times)


def matmul_gflops(size: int = 4096, repeats: int = 3) -> float:
    a = jax.random.normal(jax.random.PRNGKey(0), (size, size), jnp.float32)
    b = jax.random.normal(jax.random.PRNGKey(1), (size, size), jnp.float32)
    mm = jax.jit(jnp.matmul)
    jax.block_until_ready(mm(a, b))
    return 2.0 * size**3 / best_time(lambda: mm(a, b), repeats) / 1e9


def per_instance_flops(variables, config, instances) -> float:
    """``(encode + n * one greedy decode step) / B`` from XLA cost analysis."""
    batch, n = instances.half_sizes.shape
    encode = jax.jit(lambda v, i: decoding.encode_batch(v, config, i)[0])
    cache = encode(variables, instances)

    def step(v, c, i):
        state = jax.vmap(env.reset)(i)
        one = lambda cc, s: decoding.decode_step(v, config, cc, s)[0]
        return jax.vmap(one)(c, state)

    f_encode = flops(encode.lower(variables, instances).compile())
    f_step = flops(jax.jit(step).lower(variables, cache, instances).compile())
    return (f_encode + n * f_step) / batch


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", default="1,128,1280")
    parser.add_argument("--graph", default="knn", choices=["knn", "full"])
    args = parser.parse_args()
    batches = [int(b) for b in args.batches.split(",")]

    config = ModelConfig(graph=args.graph)
    instances = generator.make_test_set("m8_n72", max(batches))
    variables = init_params(jax.random.PRNGKey(0), config, instances)
    solver = inference.make_solver(config, "greedy")
    key = jax.random.PRNGKey(0)

    print(f"# jax {jax.__version__}, {jax.devices()[0].platform}, {os.cpu_count()} CPUs, "
          f"{platform.processor() or platform.machine()}, load avg {os.getloadavg()[0]:.2f}")
    print(f"# model: paper configuration, graph={config.graph}, k={config.k}, "
          f"{param_count(variables):,} parameters; instances (m=8, n=72), greedy")
    peak = matmul_gflops()
    print(f"# float32 4096x4096 matmul: {peak:.1f} GFLOP/s")
    fpi = per_instance_flops(variables, config, jax.tree_util.tree_map(lambda x: x[:8], instances))
    print(f"# FLOPs per instance (XLA cost analysis, encode + 72 steps): {fpi / 1e6:.1f} MFLOP")
    print()
    print("| batch | compile (s) | s / batch | ms / instance | instances / s | GFLOP/s | % of matmul |")
    print("|------:|------------:|----------:|--------------:|--------------:|--------:|------------:|")
    for batch in batches:
        part = jax.tree_util.tree_map(lambda x: x[:batch], instances)
        start = time.perf_counter()
        compiled = solver.lower(variables, part, key, 1.0).compile()
        compile_s = time.perf_counter() - start
        repeats = 5 if batch <= 16 else (2 if batch <= 256 else 1)
        jax.block_until_ready(compiled(variables, part, key, 1.0))  # warm-up
        seconds = best_time(lambda: compiled(variables, part, key, 1.0), repeats)
        gflops = fpi * batch / seconds / 1e9
        print(f"| {batch} | {compile_s:.1f} | {seconds:.3f} | {1e3 * seconds / batch:.2f} | "
              f"{batch / seconds:.0f} | {gflops:.1f} | {100 * gflops / peak:.0f}% |", flush=True)


if __name__ == "__main__":
    main()
