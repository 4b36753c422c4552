"""ARMATA's decoder networks for one decision of one instance.

- :class:`AreaDecoder` (Network I): context ``W_F[h_G, h_first, h_last,
  h_agent_start, h_agent_current, h_current_area]``, refined by multi-head
  attention over the area embeddings, then a single-head ``C * tanh``
  compatibility with every area.
- :class:`PointDecoder` (Networks II and III): a query point against a few
  candidate points (an area's 4 corners, or the exit points of its 2 patterns),
  one attention head, ``C * tanh`` logits over the candidates; optionally
  (``ModelConfig.mode_context``) plus a bilinear term in the candidates' offsets
  and a decision context (see :class:`PointDecoder`).

Logits of masked candidates are :data:`MASKED_LOGIT` (finite, so softmax,
entropy and their gradients stay NaN-free).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import linen as nn
from flax import struct

MASKED_LOGIT = -1e9


@struct.dataclass
class AreaKeys:
    """What Network I needs from the area embeddings, computed once per instance.

    Attributes:
      graph: (d,) ``h_G``, mean embedding over real areas.
      glimpse_k, glimpse_v: (N, H, d/H) attention keys and values.
      logit_k: (N, d) compatibility keys.
    """

    graph: jax.Array
    glimpse_k: jax.Array
    glimpse_v: jax.Array
    logit_k: jax.Array


class AreaDecoder(nn.Module):
    """Network I. ``precompute`` once per instance, ``__call__`` once per decision."""

    d: int
    heads: int = 8
    clip: float = 10.0

    def setup(self):
        dense = lambda name: nn.Dense(self.d, use_bias=False, name=name)
        self.w_f = dense("W_F")  # context fusion, 6d -> d
        self.w_q = dense("W_C1")  # glimpse query
        self.w_k = dense("W_A1")  # glimpse keys
        self.w_v = dense("W_A2")  # glimpse values
        self.w_o = dense("W_O1")  # multi-head output projection
        self.w_logit_q = dense("W_Q1")
        self.w_logit_k = dense("W_K1")
        init = nn.initializers.normal(1.0)
        # Stand-ins for parts of the context that do not exist yet.
        self.first_placeholder = self.param("first_placeholder", init, (self.d,))
        self.last_placeholder = self.param("last_placeholder", init, (self.d,))
        self.area_placeholder = self.param("current_area_placeholder", init, (self.d,))

    def precompute(self, node_h: jax.Array, area_mask: jax.Array) -> AreaKeys:
        """Keys/values and ``h_G`` from the area embeddings (N, d) of one instance."""
        n = node_h.shape[0]
        w = area_mask.astype(node_h.dtype)
        graph = (w @ node_h) / jnp.maximum(jnp.sum(w), 1.0)
        split = lambda x: x.reshape(n, self.heads, self.d // self.heads)
        return AreaKeys(
            graph=graph,
            glimpse_k=split(self.w_k(node_h)),
            glimpse_v=split(self.w_v(node_h)),
            logit_k=self.w_logit_k(node_h),
        )

    def __call__(
        self,
        keys: AreaKeys,
        first: jax.Array | None,
        last: jax.Array | None,
        agent_start: jax.Array,
        agent_current: jax.Array,
        current_area: jax.Array | None,
        has_first: jax.Array,
        has_current_area: jax.Array,
        glimpse_mask: jax.Array,
        logit_mask: jax.Array,
    ) -> tuple[jax.Array, jax.Array]:
        """(N,) area logits and the (d,) glimpse. ``first``/``last``/``current_area`` are (d,) area
        embeddings, replaced by the placeholders where ``has_*`` is False
        (``last`` exists exactly when ``first`` does)."""
        first = jnp.where(has_first, first, self.first_placeholder)
        last = jnp.where(has_first, last, self.last_placeholder)
        current_area = jnp.where(has_current_area, current_area, self.area_placeholder)
        context = self.w_f(
            jnp.concatenate([keys.graph, first, last, agent_start, agent_current, current_area])
        )
        dh = self.d // self.heads
        q = self.w_q(context).reshape(self.heads, dh)
        scores = jnp.einsum("hc,nhc->hn", q, keys.glimpse_k) / jnp.sqrt(dh)
        scores = jnp.where(glimpse_mask[None], scores, MASKED_LOGIT)
        attn = jax.nn.softmax(scores, axis=-1)
        glimpse = self.w_o(jnp.einsum("hn,nhc->hc", attn, keys.glimpse_v).reshape(self.d))
        compat = keys.logit_k @ self.w_logit_q(glimpse) / jnp.sqrt(self.d)
        return jnp.where(logit_mask, self.clip * jnp.tanh(compat), MASKED_LOGIT), glimpse


def unit(v: jax.Array) -> jax.Array:
    """``v / |v|`` (zero stays zero)."""
    return v / (jnp.linalg.norm(v) + 1e-9)


class PointDecoder(nn.Module):
    """Networks II/III: logits of ``points`` (P, 2) given a ``query`` point (2,).

    As in the paper, the query, keys, values and compatibility keys are affine
    maps of the raw coordinates (``W_C``, ``W_1``, ``W_2``, ``W_K`` in R^{d x 2});
    the single-head attention output goes through ``W_O`` and ``W_Q`` (d x d).
    ``context`` (optional, not in the paper): a decision-context vector. In the
    paper's form the logits are affine in the raw candidate coordinates, which
    differ by only an area's size, and the query acts only through attention over
    those nearly coincident candidates, so the choice hardly depends on where the
    agent is or goes. With a context, a bilinear term
    ``W_R(rel_i) . W_X([context, dir_q])`` is added to each logit's argument:
    ``rel_i`` the candidate's offset from the candidates' mean (scaled to unit
    size), ``dir_q`` the unit direction from that mean to the query. ``W_X``
    starts at zero, so adding it to a trained model changes nothing.
    """

    d: int = 128
    clip: float = 10.0

    @nn.compact
    def __call__(self, query: jax.Array, points: jax.Array, context: jax.Array | None = None) -> jax.Array:
        q = nn.Dense(self.d, name="W_C")(query)
        k = nn.Dense(self.d, name="W_1")(points)
        v = nn.Dense(self.d, name="W_2")(points)
        attn = jax.nn.softmax(k @ q / jnp.sqrt(self.d))
        glimpse = nn.Dense(self.d, use_bias=False, name="W_O")(attn @ v)
        compat = nn.Dense(self.d, name="W_K")(points) @ nn.Dense(self.d, use_bias=False, name="W_Q")(glimpse)
        if context is not None:
            centre = jnp.mean(points, axis=0)
            rel = points - centre
            rel = rel / (jnp.max(jnp.linalg.norm(rel, axis=-1)) + 1e-9)
            extra = jnp.concatenate([context, unit(query - centre)])
            u = nn.Dense(self.d, use_bias=False, kernel_init=nn.initializers.zeros, name="W_X")(extra)
            compat = compat + nn.Dense(self.d, use_bias=False, name="W_R")(rel) @ u
        return self.clip * jnp.tanh(compat / jnp.sqrt(self.d))
