"""The decode-step figures: sampling, greedy and a REINFORCE step, and how far
they are from this machine's matmul rate.

    python benchmarks/bench_speed.py [--repeats 3] [--parts sample,greedy,train,paper_train]

Figures (all on the ``m8_n72`` test set's first maps unless said otherwise):

- ``sample``: one sampled solution (eval mode) for each of 256 (8, 72) maps with
  the stage-2 model (a test fixture, shipped before the dynamic features);
- ``sample_shared``: 8 sampled solutions for each of 32 (8, 72) maps (the
  shipped recipe's training rollouts);
- ``method_sample8``: ``armata solve --method sample:8`` on 32 (8, 72) maps
  with the shipped model (``pipeline.solve``, optimal modes included), on one
  host thread and on the default threads, also as a share of one
  4096 x 4096 matmul's time;
- ``greedy``: greedy decoding of ONE (8, 72) map with the paper-size model
  (d = 128, 3 layers, 8 heads, agents encoder, fresh parameters);
- ``train``: one REINFORCE update of the shipped model's recipe
  (``configs/cpu_wide.yaml``: shared baseline over 8 samples) on 32 maps x 8
  samples = 256 (8, 72) solutions;
- ``paper_train``: one REINFORCE update of the paper-size model with the
  shared baseline (8 samples, as rl4co's POMO-style baselines) on 16 x 8 = 128
  (5, 40) solutions: training samples/s;
- ``paper_train_no_agents``: the same without the agents encoder.

The script imports ``armata_jax`` from ``sys.path``, so the same file measures
another checkout in the same window:
``git worktree add /tmp/base <ref> && PYTHONPATH=/tmp/base python benchmarks/bench_speed.py``
(``benchmarks/compare_speed.sh <ref>`` does both).

"% of matmul" divides the model's matrix-product FLOPs (counted from the
architecture by ``_common.model_flops``, the same count for every
implementation: one encoding per map, one decoding per solution, times 3 for a
training step's forward and backward) by the time, against a float32
4096 x 4096 matmul measured in the same run.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import os
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import matmul_gflops, model_flops, timed  # noqa: E402

import armata_jax  # noqa: E402
from armata_jax import decoding, generator, inference  # noqa: E402
from armata_jax.nn import ModelConfig, init_params  # noqa: E402
from armata_jax.train import algorithms, config as config_lib, loop  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def shipped():
    # The stage-2 model (shipped until stage 3 added dynamic features, now a
    # test fixture): docs/performance.md's figures, and faadf50's side of
    # compare_speed.sh, are measured with it.
    path = str(ROOT / "tests" / "data" / "models" / "armata_cpu")
    variables, config = inference.load_model(path)
    return variables, config


def report(label: str, seconds: float, flop: float, peak: float, extra: str = "") -> None:
    rate = flop / seconds / 1e9
    print(f"| {label} | {seconds * 1e3:.1f} ms | {extra} | {rate:.2f} GFLOP/s | {100 * rate / peak:.1f}% |",
          flush=True)


def bench_sample(peak: float, repeats: int) -> None:
    variables, config = shipped()
    maps = generator.make_test_set("m8_n72", 256)
    fn = jax.jit(lambda v, i, k: decoding.sample(v, config, i, k).cost)
    seconds = timed(fn, variables, maps, jax.random.PRNGKey(1), repeats=repeats).seconds
    enc, dec = model_flops(config, 8, 72)
    report("sample, stage-2 model, 256 x (8, 72)", seconds, 256 * (enc + dec), peak,
           f"{seconds / 256 * 1e3:.2f} ms / solution")


def bench_sample_shared(peak: float, repeats: int) -> None:
    """8 samples of each of 32 maps (the shipped recipe's training rollouts,
    ``sample:8``): code that takes ``samples=`` encodes each map once; older
    code gets the maps repeated 8 times (the same solutions)."""
    variables, config = shipped()
    maps = generator.make_test_set("m8_n72", 32)
    key = jax.random.PRNGKey(1)
    if "samples" in inspect.signature(decoding.sample).parameters:
        fn = jax.jit(lambda v, i, k: decoding.sample(v, config, i, k, samples=8).cost)
    else:
        fn = jax.jit(lambda v, i, k: decoding.sample(
            v, config, jax.tree_util.tree_map(lambda x: jnp.repeat(x, 8, axis=0), i), k).cost)
    seconds = timed(fn, variables, maps, key, repeats=repeats).seconds
    enc, dec = model_flops(config, 8, 72)
    report("sample, stage-2 model, 32 x 8 = 256 x (8, 72)", seconds, 32 * enc + 256 * dec, peak,
           f"{seconds / 256 * 1e3:.2f} ms / solution")


def bench_method_sample8(peak: float, repeats: int) -> None:
    from armata_jax import parallel, pipeline

    model = inference.shipped()
    maps = generator.make_test_set("m8_n72", 32)
    enc, dec = model_flops(model.config, 8, 72)
    matmul = 2.0 * 4096**3 / (peak * 1e9)
    for threads in sorted({1, parallel.default_threads()}):
        pipeline.solve("sample:8", maps, model=model, threads=threads, compile_apart=True)
        seconds = min(pipeline.solve("sample:8", maps, model=model, threads=threads, compile_apart=True).wall
                      for _ in range(max(1, repeats)))
        report(f"method sample:8, shipped model, 32 x (8, 72), {threads} thread(s)", seconds,
               32 * enc + 256 * dec, peak, f"{seconds / matmul:.3f} of the matmul's time")


def bench_greedy(peak: float, repeats: int) -> None:
    config = ModelConfig()
    maps = generator.make_test_set("m8_n72", 1)
    variables = init_params(jax.random.PRNGKey(0), config, maps)
    fn = jax.jit(lambda v, i: decoding.greedy(v, config, i).cost)
    seconds = timed(fn, variables, maps, repeats=5 * repeats).seconds
    enc, dec = model_flops(config, 8, 72)
    report("greedy, paper-size model, 1 x (8, 72)", seconds, enc + dec, peak, "one map")


def train_setup(part: str):
    """``(jitted step, train state, maps)`` of the ``train``, ``paper_train`` or
    ``paper_train_no_agents`` figure."""
    if part == "train":
        cfg = config_lib.load(ROOT / "configs" / "cpu_wide.yaml")
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, init_from=""))
        maps = generator.make_test_set("m8_n72", 32)
    else:
        cfg = config_lib.load(ROOT / "configs" / "paper.yaml")
        cfg = dataclasses.replace(
            cfg, reinforce=dataclasses.replace(cfg.reinforce, baseline="shared", num_samples=8))
        if part == "paper_train_no_agents":
            cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, agents_encoder=False))
        maps = generator.generate_batch(jax.random.PRNGKey(5), 5, 40, 16)
    optimizer = algorithms.make_optimizer(cfg)
    ts = loop.init_train_state(cfg, optimizer)
    step = jax.jit(lambda ts, i, k: algorithms.reinforce_step(cfg, cfg.model, optimizer, ts, i, k)[0])
    return step, ts, maps


def _bench_train(part: str, peak: float, repeats: int) -> None:
    step, ts, maps = train_setup(part)
    seconds = timed(step, ts, maps, jax.random.PRNGKey(2), repeats=repeats).seconds
    m, n = maps.agents.shape[1], maps.centers.shape[1]
    solutions = 8 * maps.agents.shape[0]
    enc, dec = model_flops(ts_config(part), m, n)
    flop = 3 * (maps.agents.shape[0] * enc + solutions * dec)
    label = {"train": "REINFORCE step, shipped recipe, 32 x 8 = 256 x (8, 72)",
             "paper_train": "REINFORCE step, paper-size model, 16 x 8 = 128 x (5, 40)",
             "paper_train_no_agents": "the same without the agents encoder (the paper's ablation)"}[part]
    # A forward and a backward (about 2x the forward): one encoding per map,
    # one decoding per solution.
    report(label, seconds, flop, peak, f"{solutions / seconds:.0f} solutions / s")


def ts_config(part: str) -> ModelConfig:
    name = "cpu_wide.yaml" if part == "train" else "paper.yaml"
    model = config_lib.load(ROOT / "configs" / name).model
    return dataclasses.replace(model, agents_encoder=False) if part == "paper_train_no_agents" else model


def bench_train(peak: float, repeats: int) -> None:
    _bench_train("train", peak, repeats)


def bench_paper_train(peak: float, repeats: int) -> None:
    _bench_train("paper_train", peak, repeats)


def bench_paper_train_no_agents(peak: float, repeats: int) -> None:
    _bench_train("paper_train_no_agents", peak, repeats)


PARTS = {"sample": bench_sample, "sample_shared": bench_sample_shared, "method_sample8": bench_method_sample8,
         "greedy": bench_greedy, "train": bench_train, "paper_train": bench_paper_train,
         "paper_train_no_agents": bench_paper_train_no_agents}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--parts", default=",".join(PARTS))
    args = parser.parse_args()
    print(f"# armata_jax from {Path(armata_jax.__file__).parent.parent}; jax {jax.__version__}, "
          f"{os.cpu_count()} CPUs, load avg {os.getloadavg()[0]:.2f}")
    peak = matmul_gflops()
    print(f"# float32 4096x4096 matmul: {peak:.1f} GFLOP/s")
    print("| figure | time | | matmul GFLOP/s | % of matmul |")
    print("|---|---:|---:|---:|---:|")
    for part in args.parts.split(","):
        PARTS[part](peak, args.repeats)


if __name__ == "__main__":
    main()
