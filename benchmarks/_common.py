"""Helpers shared by the benchmarks: timing, the machine's matmul rate, and
the model's matrix-product FLOPs counted from its architecture."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import jax
import jax.numpy as jnp

from armata_jax.nn import ModelConfig


def _this_checkouts_timing():
    """``armata_jax/timing.py`` of this checkout, loaded by path:
    ``bench_speed.py`` imports ``armata_jax`` from other checkouts too, which may lack it."""
    name = "_armata_timing"
    if name not in sys.modules:
        path = Path(__file__).resolve().parents[1] / "armata_jax" / "timing.py"
        spec = importlib.util.spec_from_file_location(name, path)
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


timed = _this_checkouts_timing().timed  # compile, then time: see armata_jax.timing


def matmul_gflops(size: int = 4096, repeats: int = 3) -> float:
    a = jax.random.normal(jax.random.PRNGKey(0), (size, size), jnp.float32)
    b = jax.random.normal(jax.random.PRNGKey(1), (size, size), jnp.float32)
    return 2.0 * size**3 / timed(jax.jit(jnp.matmul), a, b, repeats=repeats).seconds / 1e9


def model_flops(c: ModelConfig, m: int, n: int) -> tuple[float, float]:
    """``(encode, decode)`` matrix-product FLOPs of one solution of an (m, n) map:
    2 x the multiply-adds of every matrix product the architecture asks for
    (encoders once, Networks I-III and the agents encoder at each of n steps)."""
    def gcn(nodes, edges_per_node, d, layers, f_in):
        macs = nodes * f_in * d + nodes * edges_per_node * d  # node and edge embeddings
        for layer in range(layers):
            macs += 2 * nodes * d * d  # U, V
            if layer < layers - 1:
                macs += nodes * edges_per_node * d * d + 2 * nodes * d * d  # A, B, C
        return macs

    d = c.d
    k = n - 1 if c.graph == "full" else min(c.k, n - 1)
    encode = gcn(n, k, d, c.layers, 3) + 3 * n * d * d  # Network I keys, values, logit keys
    agents = gcn(m, m - 1, d, c.layers, 2) if c.agents_encoder else m * 2 * d
    encode += agents
    step = 6 * d * d + 3 * d * d + 3 * n * d  # W_F, W_C1, W_O1, W_Q1; glimpse scores, values, logits
    if c.agents_encoder:
        step += agents
    for dp, points in ((c.d_corner, 4), (c.d_pattern, 2)):
        step += 2 * dp + 3 * points * 2 * dp + 2 * dp * dp + 2 * points * dp  # II / III
        if c.mode_context:
            step += (2 * d + 7) * dp + points * 2 * dp
    return 2.0 * encode, 2.0 * n * step

