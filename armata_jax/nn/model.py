"""The ARMATA module: encode an instance once, then score one decision at a time.

:class:`ARMATA` works on ONE instance (batches are ``jax.vmap``; see
``armata_jax.decoding``). Its variables are the usual flax dict
``{"params": ..., "batch_stats": ...}``. Methods (call through ``apply``):

- :meth:`ARMATA.fold` -> :class:`Fold`, the decoder's parameter chains
  multiplied out (once per call, shared by a batch);
- :meth:`ARMATA.encode` -> :class:`Cache`, everything that stays fixed while
  decoding (area embeddings, Network I's tables, corner and exit coordinates);
- :meth:`ARMATA.query`: Network I's glimpse query for one decision (re-encodes
  the agents' current positions when the agents encoder is on);
- :meth:`ARMATA.step_tables`: with ``ModelConfig.step_layers``, Network I's
  keys and values re-encoded for one decision, and a query term.

The rest of a decision (Network I's attention and logits, Networks II/III) is
parameter-free given the fold and the cache: ``armata_jax.decoding``.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from typing import Any

import jax
import jax.numpy as jnp
from flax import linen as nn
from flax import struct

from armata_jax import checks, env, problem
from armata_jax.env import Observation
from armata_jax.nn.decoder import (
    CONTEXT_EXTRA, NUM_DYNAMIC, NUM_FREE, NUM_TIME, AreaDecoder, AreaFold, AreaTables, PointDecoder, PointFold,
    StepEncoder, area_dynamics, free_dynamics, home_dynamics, time_features,
)
from armata_jax.nn.encoder import NORMS, GraphEncoder, Normalisation, nearest_neighbours
from armata_jax.nn.weights import Weights
from armata_jax.problem import Instance

GRAPHS = ("knn", "full")
AGGREGATIONS = ("sum", "mean")


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Hyper-parameters of :class:`ARMATA` (defaults: the paper's configuration).

    Attributes:
      d: hidden size of both encoders and of Network I.
      layers: gated GCN layers in each encoder.
      heads: attention heads of Network I (must divide ``d``).
      d_corner, d_pattern: sizes of Networks II and III (``d_Lambda``, ``d_Psi``).
      clip: ``C`` of the ``C * tanh`` logit clipping.
      graph: area graph, ``"knn"`` (each area's ``k`` nearest other areas) or
        ``"full"`` (every pair of areas).
      k: neighbours per area for ``graph="knn"``.
      aggregation: ``"sum"`` or ``"mean"`` over neighbours.
      gate_norm: aggregate ``sum sigmoid(e) V h / (sum sigmoid(e) + eps)``
        (then ``aggregation`` does not matter).
      agents_encoder: a gated GCN over the agents (paper); False: a linear
        embedding of each agent's position only (the paper's ablation).
      bn_momentum: running-average momentum of batch norm (PyTorch's 0.1 = 0.9 here).
      bn_eps: epsilon of the normalisation.
      norm: the encoders' normalisation: ``"batch"`` (the paper's masked batch
        norm), ``"layer"``, ``"rms"`` (each node's or edge's features alone, no
        batch statistics) or ``"none"`` (a learned shift).
      mode_context: Networks II/III also get a decision context (Network I's
        glimpse, the chosen area, where the agent's start and the free areas
        lie) through a bilinear term (not in the paper, whose Networks II/III see
        raw coordinates only; see ``PointDecoder``).
      dynamic_features: Network I also sees, at every decision, where each area
        lies relative to the moving agent and to the others (its position and
        home against the nearest other agent's; ``decoder.area_dynamics``),
        added to the area embeddings through a learned (8, d) map that starts
        at zero (not in the paper; a cheap stand-in for its agents encoder).
      free_features: Network I also sees, at every decision, what is left
        around each area (the share of its ``k`` nearest areas still free, the
        distance to the nearest free one, the distance to the free areas'
        centroid; ``decoder.free_dynamics``), through a learned (3, d) map
        that starts at zero, as ``dynamic_features`` (not in the paper).
        Needs ``dynamic_features``.
      step_layers: transformer layers that re-encode the free areas and the
        agents before every decision (``decoder.StepEncoder``; not in the
        paper, which encodes the areas once). 0: none. Needs
        ``dynamic_features``. Costs about ``N (N + M) d + 8 N d^2`` per layer
        and decision where Network I costs ``N d``; starts as the identity, so
        it can be added to a trained model.
      time_features: Network I's query also sees how far the moving agent's
        finish so far runs ahead of the others' (``decoder.time_features``),
        through a learned (2, d) map that starts at zero, so it can be added
        to a trained model (not in the paper; for the ``"makespan"`` objective,
        where the routes' balance matters).
    """

    d: int = 128
    layers: int = 3
    heads: int = 8
    d_corner: int = 128
    d_pattern: int = 128
    clip: float = 10.0
    graph: str = "knn"
    k: int = 20
    aggregation: str = "sum"
    gate_norm: bool = True
    agents_encoder: bool = True
    bn_momentum: float = 0.9
    bn_eps: float = 1e-5
    mode_context: bool = False
    dynamic_features: bool = False
    norm: str = "batch"
    free_features: bool = False
    step_layers: int = 0
    time_features: bool = False

    def __post_init__(self):
        for name in ("d", "layers", "heads", "d_corner", "d_pattern", "k"):
            checks.positive_int(f"ModelConfig.{name}", getattr(self, name))
        if isinstance(self.step_layers, bool) or not isinstance(self.step_layers, int) or self.step_layers < 0:
            raise ValueError(f"ModelConfig.step_layers must be an int >= 0, got {self.step_layers!r}")
        if self.step_layers and not self.dynamic_features:
            raise ValueError("ModelConfig.step_layers needs dynamic_features=True (its area tokens read them)")
        if self.free_features and not self.dynamic_features:
            raise ValueError("ModelConfig.free_features needs dynamic_features=True (they extend them)")
        if self.d % self.heads:
            raise ValueError(f"ModelConfig.heads={self.heads} must divide d={self.d}")
        for name in ("gate_norm", "agents_encoder", "mode_context", "dynamic_features", "free_features"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"ModelConfig.{name} must be a bool, got {getattr(self, name)!r}")
        if self.norm not in NORMS:
            raise ValueError(f"ModelConfig.norm must be one of {NORMS}, got {self.norm!r}")
        if self.graph not in GRAPHS:
            raise ValueError(f"ModelConfig.graph must be one of {GRAPHS}, got {self.graph!r}")
        if self.aggregation not in AGGREGATIONS:
            raise ValueError(
                f"ModelConfig.aggregation must be one of {AGGREGATIONS}, got {self.aggregation!r}"
            )
        for name, lo, hi in (("clip", 0.0, float("inf")), ("bn_eps", 0.0, 1.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo < v < hi:
                raise ValueError(f"ModelConfig.{name} must be a number in ({lo}, {hi}), got {v!r}")
        m = self.bn_momentum
        if isinstance(m, bool) or not isinstance(m, (int, float)) or not 0.0 <= m < 1.0:
            raise ValueError(f"ModelConfig.bn_momentum must be in [0, 1), got {m!r}")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict of the fields."""
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        """The fields as indented, key-sorted JSON."""
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "ModelConfig":
        """Inverse of :meth:`to_dict`; unknown keys are a ``ValueError``."""
        if not isinstance(data, dict):
            raise ValueError(f"a model config must be a JSON object, got {type(data).__name__}")
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown ModelConfig fields {unknown}; known: {sorted(known)}")
        return cls(**data)


@struct.dataclass
class Fold:
    """The parameter chains of Networks I-III multiplied out (per call, shared
    by every instance; see ``armata_jax.nn.decoder``).

    ``current``: (2, d) and (d,) mapping the moving agent's position to its
    part of the glimpse query, when the agents encoder is off (its embedding is
    then linear); None with the agents encoder. ``context_raw`` (d, 4),
    ``context_node`` (d, 4), ``context_extra`` (5, 4): Networks II (columns 0-1)
    and III (2-3)'s context term from Network I's raw attention output, the
    chosen area's embedding and the five geometric inputs (None without
    ``mode_context``).
    """

    area: AreaFold
    corner: PointFold
    pattern: PointFold
    current: tuple[jax.Array, jax.Array] | None
    context_raw: jax.Array | None
    context_node: jax.Array | None
    context_extra: jax.Array | None
    time: jax.Array | None = None


@struct.dataclass
class Cache:
    """Per-instance quantities fixed during decoding (output of :meth:`ARMATA.encode`).

    Attributes:
      node_h: (N, d) area embeddings ``h^L``.
      area: Network I's tables (:class:`~armata_jax.nn.decoder.AreaTables`).
      corners: (N, 4, 2) corner coordinates.
      exits: (N, 4, 2, 2) exit point of each (corner, pattern), ``problem.mode_points``.
      context_node: (N, 4) each area's embedding times ``Fold.context_node``
        (None without ``mode_context``).
      homes: (M, N, 4) the fixed part of Network I's dynamic features for each
        moving agent (``decoder.home_dynamics`` of the agents' homes; None
        without ``dynamic_features``).
      home_xy: (M, 2) the agents' homes (``Instance.homes``).
      centers, area_mask, agent_mask: the instance's, read by the step.
      neighbours, neighbour_dist: (N, K) each area's ``K = min(k, N - 1)``
        nearest real areas and their distances (``encoder.nearest_neighbours``),
        for ``free_features`` (None without).
    """

    node_h: jax.Array
    area: AreaTables
    corners: jax.Array
    exits: jax.Array
    context_node: jax.Array | None
    homes: jax.Array | None
    home_xy: jax.Array
    centers: jax.Array
    area_mask: jax.Array
    agent_mask: jax.Array
    neighbours: jax.Array | None = None
    neighbour_dist: jax.Array | None = None


class ARMATA(nn.Module):
    """ARMATA on one (possibly padded) instance.

    ``axis_name``: the vmapped batch axis over which training-mode batch-norm
    statistics are summed (None: this instance only).
    """

    config: ModelConfig
    axis_name: str | tuple[str, ...] | None = None

    def setup(self):
        c = self.config
        graph_encoder = lambda graph, name: GraphEncoder(
            c.d, c.layers, graph, c.k, c.aggregation, c.gate_norm,
            Normalisation(c.norm, c.bn_momentum, c.bn_eps, self.axis_name), name=name,
        )
        self.nodes_encoder = graph_encoder(c.graph, "nodes_encoder")
        if c.agents_encoder:
            # Agents are few (m <= ~12): fully connected.
            self.agents_encoder = graph_encoder("full", "agents_encoder")
        else:
            self.agents_embed = Weights(c.d, name="agents_embed")
        context = 2 * c.d + CONTEXT_EXTRA if c.mode_context else 0
        self.network_1 = AreaDecoder(
            c.d, c.heads, c.clip, NUM_DYNAMIC if c.dynamic_features else 0,
            NUM_FREE if c.free_features else 0, name="network_1")
        self.network_2 = PointDecoder(c.d_corner, c.clip, context, name="network_2")
        self.network_3 = PointDecoder(c.d_pattern, c.clip, context, name="network_3")
        if c.step_layers:
            self.step_encoder = StepEncoder(c.d, c.heads, c.step_layers, 2 * c.d, name="step_encoder")
        if c.time_features:
            self.time_query = self.param("time_query", nn.initializers.zeros, (NUM_TIME, c.d))

    def embed_agents(
        self, positions: jax.Array, agent_mask: jax.Array, train: bool = False,
        update_stats: bool = False,
    ) -> jax.Array:
        """(M, d) embeddings of agents at ``positions`` (M, 2)."""
        if self.config.agents_encoder:
            return self.agents_encoder(
                positions, positions, agent_mask, train=train, update_stats=update_stats
            )
        kernel, bias = self.agents_embed(2)
        return positions @ kernel + bias

    def fold(self) -> Fold:
        """Multiply out the decoder's parameter chains (once per call, outside any vmap)."""
        c = self.config
        area = self.network_1.fold()
        current = None
        if not c.agents_encoder:
            kernel, bias = self.agents_embed(2)
            current = (kernel @ area.q_blocks[4], bias @ area.q_blocks[4])
        corner, pattern = self.network_2.fold(), self.network_3.fold()
        raw = node = extra = None
        if c.mode_context:
            d = c.d
            both = jnp.concatenate([corner.context, pattern.context], axis=1)  # (E + 2, 4)
            raw, node, extra = area.out @ both[:d], both[d:2 * d], both[2 * d:2 * d + CONTEXT_EXTRA]
        return Fold(area, corner, pattern, current, raw, node, extra,
                    self.time_query if c.time_features else None)

    def encode(
        self, instance: Instance, fold: Fold, train: bool = False, update_stats: bool = False
    ) -> Cache:
        """Encode areas and agents' start positions of one instance."""
        features = problem.area_features(instance)
        node_h = self.nodes_encoder(
            features, instance.centers, instance.area_mask, train=train, update_stats=update_stats
        )
        start_h = self.embed_agents(instance.agents, instance.agent_mask, train, update_stats)
        _, exits = problem.mode_points(instance)
        neighbours = neighbour_dist = None
        if self.config.free_features:
            neighbours, neighbour_dist = nearest_neighbours(instance.centers, instance.area_mask, self.config.k)
        return Cache(
            node_h=node_h,
            area=self.network_1.tables(fold.area, node_h, instance.area_mask, start_h),
            corners=problem.corners(instance.centers, instance.half_sizes),
            exits=exits,
            context_node=None if fold.context_node is None else node_h @ fold.context_node,
            homes=(
                home_dynamics(instance.centers, instance.homes, instance.agent_mask)
                if self.config.dynamic_features else None
            ),
            home_xy=instance.homes,
            centers=instance.centers,
            area_mask=instance.area_mask,
            agent_mask=instance.agent_mask,
            neighbours=neighbours,
            neighbour_dist=neighbour_dist,
        )

    def query(self, fold: Fold, cache: Cache, obs: Observation, train: bool = False) -> jax.Array:
        """Network I's (d,) glimpse query for a decision: the context
        ``W_F[h_G, h_first, h_last, h_agent_start, h_agent_current,
        h_current_area]`` times ``W_C1``, as a sum of table rows.

        ``h_first``/``h_last`` are the first and latest area of the global
        partial tour (the paper's pi'_1, pi'_{t-1}); ``h_current_area`` is the
        moving agent's own latest area; placeholders where they do not exist.
        """
        t = cache.area
        n = t.q_first.shape[0] - 1
        row = lambda table, i: table[jnp.where(i >= 0, jnp.minimum(i, n - 1), n)]
        a = obs.agent
        if fold.current is None:
            current = self.embed_agents(obs.position, cache.agent_mask, train)[a] @ fold.area.q_blocks[4]
        else:
            current = obs.position[a] @ fold.current[0] + fold.current[1]
        # h_last exists exactly when h_first does.
        last = jnp.where(obs.first >= 0, obs.last, -1)
        query = (t.q_const + row(t.q_first, obs.first) + row(t.q_last, last) + t.q_start[a]
                 + current + row(t.q_own, obs.own))
        if fold.time is None:
            return query
        if obs.finish is None:
            raise ValueError("a model with time_features needs each agent's finish time in the observation")
        return query + time_features(obs.finish, a, cache.agent_mask) @ fold.time

    def step_tables(
        self, fold: Fold, cache: Cache, obs: Observation, dynamics: jax.Array
    ) -> tuple[AreaTables, jax.Array]:
        """Network I's tables with keys and values of the areas re-encoded for
        this decision (``step_layers``), and the (d,) term the step encoder adds
        to the glimpse query. ``dynamics``: :meth:`dynamics` of ``obs``."""
        x, query = self.step_encoder(
            cache.node_h, dynamics, obs.mask, obs.position, cache.home_xy, obs.agent, cache.agent_mask)
        glimpse_k, glimpse_v, logit_k = self.network_1.keys(fold.area, x)
        return cache.area.replace(glimpse_k=glimpse_k, glimpse_v=glimpse_v, logit_k=logit_k), query

    @staticmethod
    def dynamics(cache: Cache, obs: Observation) -> jax.Array | None:
        """Network I's (N, F) per-area features for a decision (the dynamic
        features, then the free ones with ``free_features``), or None
        (``ModelConfig.dynamic_features`` off)."""
        if cache.homes is None:
            return None
        features = area_dynamics(cache.centers, cache.homes, obs.position, obs.agent, cache.agent_mask)
        if cache.neighbours is None:
            return features
        free = free_dynamics(cache.centers, cache.neighbours, cache.neighbour_dist, obs.mask)
        return jnp.concatenate([features, free], axis=1)

    def __call__(self, instance: Instance, train: bool = False):
        """Touch every sub-network once (used by ``init``)."""
        fold = self.fold()
        cache = self.encode(instance, fold, train)
        obs = env.observation(env.reset(instance))
        if self.config.step_layers:
            self.step_tables(fold, cache, obs, self.dynamics(cache, obs))
        return self.query(fold, cache, obs, train)


def init_params(
    key: jax.Array, model_config: ModelConfig, example_instance: Instance
) -> dict[str, Any]:
    """Fresh variables ``{"params", "batch_stats"}`` (running mean 0, var 1).

    ``example_instance`` may be one instance or a batch (the first is used);
    the variables do not depend on its size.
    """
    if example_instance.half_sizes.ndim == 2:
        example_instance = jax.tree_util.tree_map(lambda x: x[0], example_instance)
    return _init(key, model_config, example_instance)


# Jitted: run eagerly, init dispatches (and compiles) every op on its own.
@functools.partial(jax.jit, static_argnums=1)
def _init(key, model_config, example_instance):
    variables = ARMATA(model_config).init(key, example_instance)
    # Without batch norm the collection is empty; it stays, so every model has both.
    return {"params": variables["params"], "batch_stats": variables.get("batch_stats", {})}


def param_count(variables) -> int:
    """Number of trainable parameters (the ``params`` collection only)."""
    params = variables["params"] if "params" in variables else variables
    return sum(int(x.size) for x in jax.tree_util.tree_leaves(params))
