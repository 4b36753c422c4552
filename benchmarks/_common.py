"""Helpers shared by the benchmarks: timing, the machine's matmul rate, and
the model's matrix-product FLOPs counted from its architecture."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp

from armata_jax.nn import ModelConfig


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
