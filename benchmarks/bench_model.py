"""Decoding speed of the paper-size ARMATA model on this machine: greedy and sampling.

Prints, for batches of (m=8, n=72) instances (the m8_n72 test set): compile
time, seconds per instance after compilation, and the achieved rate of the
model's matrix-product FLOPs (counted from the architecture,
``_common.model_flops``: the same count for every implementation of the same
model) next to a large float32 matmul measured in the same run.

    python benchmarks/bench_model.py [--batches 1,128,1280] [--graph knn|full] [--agents-encoder on|off]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import matmul_gflops, model_flops, timed  # noqa: E402

from armata_jax import generator, pipeline, solver  # noqa: E402
from armata_jax.nn import ModelConfig, init_params, param_count  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batches", default="1,128,1280")
    parser.add_argument("--graph", default="knn", choices=["knn", "full"])
    parser.add_argument("--agents-encoder", default="on", choices=["on", "off"])
    args = parser.parse_args()
    batches = [int(b) for b in args.batches.split(",")]

    config = ModelConfig(graph=args.graph, agents_encoder=args.agents_encoder == "on")
    instances = generator.make_test_set("m8_n72", max(batches))
    variables = init_params(jax.random.PRNGKey(0), config, instances)
    key = jax.random.PRNGKey(0)

    print(f"# jax {jax.__version__}, {jax.devices()[0].platform}, {os.cpu_count()} CPUs, "
          f"{platform.processor() or platform.machine()}, load avg {os.getloadavg()[0]:.2f}")
    print(f"# model: paper configuration, graph={config.graph}, k={config.k}, agents encoder "
          f"{args.agents_encoder}, {param_count(variables):,} parameters; instances (m=8, n=72)")
    peak = matmul_gflops()
    print(f"# float32 4096x4096 matmul: {peak:.1f} GFLOP/s")
    enc, dec = model_flops(config, 8, 72)
    print(f"# matrix-product FLOPs per solution: {(enc + dec) / 1e6:.1f} M (encode {enc / 1e6:.1f} M)")
    print()
    print("| strategy | batch | compile (s) | s / batch | ms / instance | instances / s | GFLOP/s | % of matmul |")
    print("|---|------:|------------:|----------:|--------------:|--------------:|--------:|------------:|")
    for strategy in ("greedy", "sample:1"):
        decode = solver.make_solver(config, pipeline.parse_method(strategy).decoder)  # the network's modes
        for batch in batches:
            part = jax.tree_util.tree_map(lambda x: x[:batch], instances)
            repeats = 5 if batch <= 16 else (2 if batch <= 256 else 1)
            run = timed(decode, variables, part, key, 1.0, repeats=repeats, warmup=1)
            compile_s, seconds = run.compile_seconds, run.seconds
            gflops = (enc + dec) * batch / seconds / 1e9
            print(f"| {strategy} | {batch} | {compile_s:.1f} | {seconds:.3f} | {1e3 * seconds / batch:.2f} | "
                  f"{batch / seconds:.0f} | {gflops:.1f} | {100 * gflops / peak:.0f}% |", flush=True)


if __name__ == "__main__":
    main()
