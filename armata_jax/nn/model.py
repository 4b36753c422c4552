"""The ARMATA module: encode an instance once, then score one decision at a time.

:class:`ARMATA` works on ONE instance (batches are ``jax.vmap``; see
``armata_jax.decoding``). Its variables are the usual flax dict
``{"params": ..., "batch_stats": ...}``. Methods (call through ``apply``):

- :meth:`ARMATA.encode` -> :class:`Cache`, everything that stays fixed while
  decoding (area embeddings, Network I keys/values, ``h_G``, the agents' start
  embeddings, corner and exit coordinates);
- :meth:`ARMATA.area_logits` (Network I, re-encodes the agents' current
  positions), :meth:`ARMATA.corner_logits` (Network II),
  :meth:`ARMATA.pattern_logits` (Network III).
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

from armata_jax import env, problem
from armata_jax.env import State
from armata_jax.nn.decoder import AreaDecoder, AreaKeys, PointDecoder, unit
from armata_jax.nn.encoder import GraphEncoder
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
      bn_eps: batch-norm epsilon.
      mode_context: Networks II/III also get a decision context (Network I's
        glimpse, the chosen area, where the agent's start and the free areas
        lie) through a bilinear term (not in the paper, whose Networks II/III see
        raw coordinates only; see ``PointDecoder``).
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

    def __post_init__(self):
        def positive_int(name):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"ModelConfig.{name} must be a positive int, got {v!r}")

        for name in ("d", "layers", "heads", "d_corner", "d_pattern", "k"):
            positive_int(name)
        if self.d % self.heads:
            raise ValueError(f"ModelConfig.heads={self.heads} must divide d={self.d}")
        for name in ("gate_norm", "agents_encoder", "mode_context"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"ModelConfig.{name} must be a bool, got {getattr(self, name)!r}")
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
class Cache:
    """Per-instance quantities fixed during decoding (output of :meth:`ARMATA.encode`).

    Attributes:
      node_h: (N, d) area embeddings ``h^L``.
      area_keys: Network I keys/values and ``h_G``.
      agent_start_h: (M, d) embeddings of the agents' start positions.
      corners: (N, 4, 2) corner coordinates.
      exits: (N, 4, 2, 2) exit point of each (corner, pattern), ``problem.mode_points``.
    """

    node_h: jax.Array
    area_keys: AreaKeys
    agent_start_h: jax.Array
    corners: jax.Array
    exits: jax.Array


class ARMATA(nn.Module):
    """ARMATA on one (possibly padded) instance.

    ``axis_name``: the vmapped batch axis over which training-mode batch-norm
    statistics are summed (None: this instance only).
    """

    config: ModelConfig
    axis_name: str | None = None

    def setup(self):
        c = self.config
        graph_encoder = lambda graph, name: GraphEncoder(
            c.d, c.layers, graph, c.k, c.aggregation, c.gate_norm,
            c.bn_momentum, c.bn_eps, self.axis_name, name=name,
        )
        self.nodes_encoder = graph_encoder(c.graph, "nodes_encoder")
        if c.agents_encoder:
            # Agents are few (m <= ~12): fully connected.
            self.agents_encoder = graph_encoder("full", "agents_encoder")
        else:
            self.agents_embed = nn.Dense(c.d, name="agents_embed")
        self.network_1 = AreaDecoder(c.d, c.heads, c.clip, name="network_1")
        self.network_2 = PointDecoder(c.d_corner, c.clip, name="network_2")
        self.network_3 = PointDecoder(c.d_pattern, c.clip, name="network_3")

    def embed_agents(
        self, positions: jax.Array, agent_mask: jax.Array, train: bool = False,
        update_stats: bool = False,
    ) -> jax.Array:
        """(M, d) embeddings of agents at ``positions`` (M, 2)."""
        if self.config.agents_encoder:
            return self.agents_encoder(
                positions, positions, agent_mask, train=train, update_stats=update_stats
            )
        return self.agents_embed(positions)

    def encode(self, instance: Instance, train: bool = False, update_stats: bool = False) -> Cache:
        """Encode areas and agents' start positions of one instance."""
        features = problem.area_features(instance)
        node_h = self.nodes_encoder(
            features, instance.centers, instance.area_mask, train=train, update_stats=update_stats
        )
        _, exits = problem.mode_points(instance)
        return Cache(
            node_h=node_h,
            area_keys=self.network_1.precompute(node_h, instance.area_mask),
            agent_start_h=self.embed_agents(
                instance.agents, instance.agent_mask, train, update_stats
            ),
            corners=problem.corners(instance.centers, instance.half_sizes),
            exits=exits,
        )

    def area_logits(
        self, cache: Cache, state: State, mask: jax.Array, train: bool = False,
        with_glimpse: bool = False,
    ) -> jax.Array | tuple[jax.Array, jax.Array]:
        """Network I: (N,) logits of the current agent's next area; ``mask`` (N,)
        the areas it may take (used for both the glimpse and the logits).
        ``with_glimpse``: also return the (d,) glimpse (for ``mode_context``).

        Context: ``h_first``/``h_last`` are the first and latest area of the
        global partial tour (decisions 0 and t-1, the paper's pi'_1, pi'_{t-1});
        ``h_current_area`` is the current agent's own latest area.
        """
        n = cache.node_h.shape[0]
        a = state.current_agent
        t = state.step
        current_h = self.embed_agents(state.position, state.instance.agent_mask, train)[a]
        node = lambda i: cache.node_h[jnp.clip(i, 0, n - 1)]
        own = state.last_area[a]
        logits, glimpse = self.network_1(
            cache.area_keys,
            first=node(state.area[0]),
            last=node(state.area[jnp.maximum(t - 1, 0)]),
            agent_start=cache.agent_start_h[a],
            agent_current=current_h,
            current_area=node(own),
            has_first=t > 0,
            has_current_area=own >= 0,
            glimpse_mask=mask,
            logit_mask=mask,
        )
        return (logits, glimpse) if with_glimpse else logits

    def mode_context(
        self, cache: Cache, state: State, mask: jax.Array, glimpse: jax.Array, area: jax.Array
    ) -> jax.Array | None:
        """Networks II/III's context (None unless ``mode_context``): Network I's
        glimpse, the chosen area's embedding, the unit directions from the area to
        the agent's start and to the centroid of the other free areas, and the
        fraction of areas still free."""
        if not self.config.mode_context:
            return None
        centre = jnp.mean(cache.corners[area], axis=0)
        others = (mask & (jnp.arange(mask.shape[0]) != area)).astype(centre.dtype)
        centroid = others @ state.instance.centers / jnp.maximum(others.sum(), 1.0)
        home = state.instance.agents[state.current_agent]
        real = jnp.maximum(state.instance.area_mask.sum(), 1).astype(centre.dtype)
        return jnp.concatenate([
            glimpse, cache.node_h[area], unit(home - centre),
            jnp.where(others.sum() > 0, unit(centroid - centre), 0.0), (others.sum() / real)[None],
        ])

    def corner_logits(
        self, position: jax.Array, corners: jax.Array, context: jax.Array | None = None
    ) -> jax.Array:
        """Network II: (4,) logits of the start corner, agent at ``position`` (2,)."""
        return self.network_2(position, corners, context)

    def pattern_logits(
        self, corner: jax.Array, exits: jax.Array, context: jax.Array | None = None
    ) -> jax.Array:
        """Network III: (2,) logits of the pattern, entering at ``corner`` (2,)
        with pattern exits ``exits`` (2, 2)."""
        return self.network_3(corner, exits, context)

    def __call__(self, instance: Instance, train: bool = False):
        """Touch every sub-network once (used by ``init``)."""
        cache = self.encode(instance, train)
        state = env.reset(instance)
        area, glimpse = self.area_logits(cache, state, env.action_mask(state), train, with_glimpse=True)
        context = self.mode_context(cache, state, env.action_mask(state), glimpse, jnp.zeros((), jnp.int32))
        corner = self.corner_logits(state.position[0], cache.corners[0], context)
        pattern = self.pattern_logits(cache.corners[0, 0], cache.exits[0, 0], context)
        return area, corner, pattern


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
    return {"params": variables["params"], "batch_stats": variables["batch_stats"]}


def param_count(variables) -> int:
    """Number of trainable parameters (the ``params`` collection only)."""
    params = variables["params"] if "params" in variables else variables
    return sum(int(x.size) for x in jax.tree_util.tree_leaves(params))
