"""Residual gated graph ConvNet encoder (Bresson & Laurent) with masked batch norm
(or, ``norm``, a normalisation without batch statistics).

One layer, for node ``i`` and edge ``(i, j)`` (``j`` a neighbour of ``i``)::

    h_i <- h_i + ReLU(BN(U h_i + AG_j(sigmoid(e_ij) * V h_j)))
    e_ij <- e_ij + ReLU(BN(A e_ij + B h_i + C h_j))

Everything here works on ONE instance (no batch axis); batches are ``jax.vmap``.
Batch-norm statistics in training mode are summed over the vmapped axis named
``axis_name`` (so they cover the real nodes/edges of the whole batch); in eval
mode the running averages are used, so an instance's output depends only on
itself. Padded nodes never send messages and never enter the statistics.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import linen as nn

from armata_jax import problem
from armata_jax.nn.weights import Weights

# Gate-normalised aggregation divides by sum(sigmoid(e)); a node with no real
# neighbour (n = 1, or a padded node) then gets 0 instead of 0/0.
GATE_EPS = 1e-6


class MaskedBatchNorm(nn.Module):
    """Batch norm over the last axis using only the entries where ``mask`` holds.

    ``train=True``: normalise with the masked mean/variance of this call (summed
    over the vmapped ``axis_name`` when given); if ``update_stats`` also fold
    them into the running averages (collection ``batch_stats``).
    ``train=False``: normalise with the running averages.
    """

    momentum: float = 0.9
    epsilon: float = 1e-5
    axis_name: str | tuple[str, ...] | None = None

    @nn.compact
    def __call__(
        self, x: jax.Array, mask: jax.Array, *, train: bool, update_stats: bool = False
    ) -> jax.Array:
        features = x.shape[-1]
        ra_mean = self.variable("batch_stats", "mean", jnp.zeros, (features,), jnp.float32)
        ra_var = self.variable("batch_stats", "var", jnp.ones, (features,), jnp.float32)
        scale = self.param("scale", nn.initializers.ones, (features,))
        bias = self.param("bias", nn.initializers.zeros, (features,))
        if train:
            axes = tuple(range(x.ndim - 1))
            w = mask[..., None]
            count = self._sum(jnp.sum(mask.astype(x.dtype)))
            count = jnp.maximum(count, 1.0)
            mean = self._sum(jnp.sum(jnp.where(w, x, 0.0), axes)) / count
            # Two passes (mean first) rather than E[x^2] - E[x]^2: no cancellation.
            var = self._sum(jnp.sum(jnp.where(w, jnp.square(x - mean), 0.0), axes)) / count
            if update_stats and not self.is_initializing():
                m = self.momentum
                ra_mean.value = m * ra_mean.value + (1.0 - m) * jax.lax.stop_gradient(mean)
                ra_var.value = m * ra_var.value + (1.0 - m) * jax.lax.stop_gradient(var)
        else:
            mean, var = ra_mean.value, ra_var.value
        return (x - mean) * jax.lax.rsqrt(var + self.epsilon) * scale + bias

    def _sum(self, x: jax.Array) -> jax.Array:
        return x if self.axis_name is None else jax.lax.psum(x, self.axis_name)


NORMS = ("batch", "layer", "rms", "none")


class FeatureNorm(nn.Module):
    """A normalisation without batch statistics, of each entry over its features:
    ``layer`` (mean and variance), ``rms`` (root mean square) or ``none`` (a
    learned shift only, standing in for the biases batch norm absorbs). The
    call takes :class:`MaskedBatchNorm`'s arguments and ignores ``mask``,
    ``train`` and ``update_stats``: an entry's output depends on itself only."""

    kind: str = "layer"
    epsilon: float = 1e-5

    @nn.compact
    def __call__(self, x: jax.Array, mask: jax.Array, *, train: bool, update_stats: bool = False) -> jax.Array:
        features = x.shape[-1]
        bias = self.param("bias", nn.initializers.zeros, (features,))
        if self.kind == "none":
            return x + bias
        scale = self.param("scale", nn.initializers.ones, (features,))
        if self.kind == "layer":
            x = x - jnp.mean(x, axis=-1, keepdims=True)
        return x * jax.lax.rsqrt(jnp.mean(jnp.square(x), axis=-1, keepdims=True) + self.epsilon) * scale + bias


@dataclasses.dataclass(frozen=True)
class Normalisation:
    """Which normalisation the gated GCN layers apply, and its settings
    (``kind`` one of :data:`NORMS`; ``momentum`` and ``axis_name`` are batch
    norm's)."""

    kind: str = "batch"
    momentum: float = 0.9
    epsilon: float = 1e-5
    axis_name: str | tuple[str, ...] | None = None

    def make(self, name: str) -> nn.Module:
        if self.kind == "batch":
            return MaskedBatchNorm(self.momentum, self.epsilon, self.axis_name, name=name)
        return FeatureNorm(self.kind, self.epsilon, name=name)


def nearest_neighbours(positions: jax.Array, node_mask: jax.Array, k: int) -> tuple[jax.Array, jax.Array]:
    """``problem.nearest_areas`` with ``K = min(k, N-1)`` (at least 1): the
    knn graph's neighbours and their distances (``inf`` past the real ones)."""
    return problem.nearest_areas(positions, node_mask, max(1, min(k, positions.shape[0] - 1)))


def build_graph(
    positions: jax.Array, node_mask: jax.Array, kind: str, k: int
) -> tuple[jax.Array | None, jax.Array, jax.Array]:
    """Neighbour structure of one instance.

    Returns ``(neighbours, edge_mask, edge_length)``:
      - ``kind="full"``: ``neighbours`` is None (every node is a neighbour,
        (N, N) edges); ``edge_mask`` excludes self-loops and padded nodes.
      - ``kind="knn"``: ``neighbours`` (N, K) int32 indices of each node's
        ``K = min(k, N-1)`` nearest real other nodes (``problem.nearest_areas``);
        slots beyond the number of real other nodes are masked.
    ``edge_length`` is the centre-to-centre distance (0 on masked edges).
    """
    n = positions.shape[0]
    if kind == "full":
        dist = problem.distance(positions[:, None], positions[None, :])
        candidate = node_mask[:, None] & node_mask[None, :] & ~jnp.eye(n, dtype=bool)
        return None, candidate, jnp.where(candidate, dist, 0.0)
    nbr, dist = nearest_neighbours(positions, node_mask, k)
    valid = jnp.isfinite(dist) & node_mask[:, None]
    # Sanitised: an inf on a masked edge would give NaN gradients through Dense.
    return nbr, valid, jnp.where(valid, dist, 0.0)


def _gather(x: jax.Array, neighbours: jax.Array | None) -> jax.Array:
    """``x_j`` for every edge: (N, K, d) gathered, or (1, N, d) broadcast for the full graph."""
    return x[None] if neighbours is None else x[neighbours]


class GatedGCNLayer(nn.Module):
    """One residual gated GCN layer; ``update_edges=False`` skips the edge update
    (the last layer: no output depends on it, so its A, B, C are not created).

    ``e`` is the (.., K, d) edge features, or, for the first layer, the pair
    ``(length, (w, b))`` of edge lengths (.., K) and the edge embedding: then
    ``e = length w + b`` and ``A e = length (w A) + b A`` are outer products, not
    a (.., K, d) x (d, d) product (the same function; the largest product of
    the layer is gone).
    """

    d: int
    aggregation: str = "sum"
    gate_norm: bool = True
    update_edges: bool = True
    norm: Normalisation = Normalisation()

    @nn.compact
    def __call__(self, h, e, neighbours, edge_mask, node_mask, *, train, update_stats):
        # No biases: every linear map here is followed by a normalisation whose
        # shift absorbs them.
        weight = lambda name: Weights(self.d, use_bias=False, name=name)(self.d)[0]
        bn = self.norm.make
        affine = isinstance(e, tuple)
        if affine:
            length, (w_e, b_e) = e
            e = length[..., None] * w_e + b_e
        m = edge_mask[..., None]
        gate = jax.nn.sigmoid(e)
        messages = jnp.sum(jnp.where(m, gate * _gather(h @ weight("V"), neighbours), 0.0), axis=1)
        if self.gate_norm:
            messages = messages / (jnp.sum(jnp.where(m, gate, 0.0), axis=1) + GATE_EPS)
        elif self.aggregation == "mean":
            count = jnp.sum(edge_mask.astype(h.dtype), axis=1, keepdims=True)
            messages = messages / jnp.maximum(count, 1.0)
        h_pre = h @ weight("U") + messages
        h_new = h + nn.relu(bn("bn_h")(h_pre, node_mask, train=train, update_stats=update_stats))
        if not self.update_edges:
            return h_new, e
        a = weight("A")
        a_e = length[..., None] * (w_e @ a) + b_e @ a if affine else e @ a
        e_pre = a_e + (h @ weight("B"))[:, None] + _gather(h @ weight("C"), neighbours)
        e_new = e + nn.relu(bn("bn_e")(e_pre, edge_mask, train=train, update_stats=update_stats))
        return h_new, e_new


class GraphEncoder(nn.Module):
    """``layers`` gated GCN layers over a graph of points.

    Inputs of one instance: ``features`` (N, f) projected to ``h^0``; ``positions``
    (N, 2) whose distances (projected) give ``e^0`` and, for ``graph="knn"``, the
    neighbours; ``node_mask`` (N,) real nodes. Returns ``h^L`` (N, d).
    """

    d: int
    layers: int
    graph: str = "knn"
    k: int = 20
    aggregation: str = "sum"
    gate_norm: bool = True
    norm: Normalisation = Normalisation()

    @nn.compact
    def __call__(self, features, positions, node_mask, *, train: bool, update_stats: bool = False):
        neighbours, edge_mask, length = build_graph(positions, node_mask, self.graph, self.k)
        h = nn.Dense(self.d, name="node_embed")(features)
        w_e, b_e = Weights(self.d, name="edge_embed")(1)
        e = (length, (w_e[0], b_e))
        for layer in range(self.layers):
            h, e = GatedGCNLayer(
                self.d,
                self.aggregation,
                self.gate_norm,
                update_edges=layer < self.layers - 1,
                norm=self.norm,
                name=f"layer_{layer}",
            )(h, e, neighbours, edge_mask, node_mask, train=train, update_stats=update_stats)
        return h
