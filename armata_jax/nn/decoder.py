"""ARMATA's decoder networks, folded for a fast decision step.

- :class:`AreaDecoder` (Network I): context ``W_F[h_G, h_first, h_last,
  h_agent_start, h_agent_current, h_current_area]``, refined by multi-head
  attention over the area embeddings, then a single-head ``C * tanh``
  compatibility with every area.
- :class:`PointDecoder` (Networks II and III): a query point against a few
  candidate points (an area's 4 corners, or the exit points of its 2 patterns),
  one attention head, ``C * tanh`` logits over the candidates; optionally
  (``ModelConfig.mode_context``) plus a bilinear term in the candidates' offsets
  and a decision context (see :class:`PointDecoder`).

The parameters are those of the networks as written (``nn.Dense`` names,
shapes and initialisers), but a decision never multiplies by them one after
another. Every chain of linear maps is multiplied out once per call
(:meth:`AreaDecoder.fold`, :meth:`PointDecoder.fold`), and everything that
depends only on the instance is tabulated once per instance
(:meth:`AreaDecoder.tables`). Then:

- Network I's query is a sum of table rows, and a decision reads each of its
  three key tables once, in the layout the step reads contiguously
  (``(heads, d/heads, N)`` for the attention);
- Networks II and III reduce to 2 x 2 matrices on the raw coordinates (their
  inputs are points in the plane), so they cost almost nothing.

This is the same function as the unfolded networks; only the float rounding
differs (``tests/test_decode_reference.py`` checks decisions and
log-probabilities against the unfolded code).

Optionally (``ModelConfig.step_layers``, not in the paper) :class:`StepEncoder`
re-encodes the remaining problem before every decision of Network I: a few
transformer layers over the free areas and the agents, whose output replaces
the static area embeddings in Network I's keys and values for that decision.

Logits of masked candidates are :data:`MASKED_LOGIT` (finite, so softmax,
entropy and their gradients stay NaN-free).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import linen as nn
from flax import struct

from armata_jax import problem
from armata_jax.nn.weights import Weights

MASKED_LOGIT = -1e9
CONTEXT_EXTRA = 5  # unit(home - centre), unit(free centroid - centre), free fraction
# Per-area features of a decision (ModelConfig.dynamic_features), see area_dynamics.
NUM_DYNAMIC = 8
# Per-area features of what is left (ModelConfig.free_features), see free_dynamics.
NUM_FREE = 3
# Features of the moving agent's time against the others' (ModelConfig.time_features), see time_features.
NUM_TIME = 2
_NO_OTHER = 2.0  # a distance beyond any on the unit map: "no other agent"


@struct.dataclass
class AreaFold:
    """Network I's parameter chains, multiplied out (shared by all instances).

    ``q_blocks`` (6, d, d): block ``b`` of ``W_F`` times ``W_C1``, so the
    glimpse query is ``sum_b x_b @ q_blocks[b]`` over the six context inputs;
    ``out_logit`` (d, d): ``W_O1 W_Q1 W_K1^T`` applied to the area embeddings
    gives the compatibility keys of the raw attention output; ``out``: ``W_O1``.
    """

    q_blocks: jax.Array
    out: jax.Array
    out_logit: jax.Array
    placeholders: jax.Array  # (3, d): first, last, current area
    # With dynamic features: (F, d), the feature embedding E times the
    # compatibility keys' map (scaled); None without.
    dyn_logit: jax.Array | None = None


@struct.dataclass
class AreaTables:
    """Network I's per-instance tables (one instance; vmapped for a batch).

    Attributes:
      q_const: (d,) the query part from ``h_G`` (plus any constant term).
      q_first, q_last, q_own: (N + 1, d) the query part of each area as the
        tour's first, latest, or the agent's own latest area; row N: none yet
        (the placeholder).
      q_start: (M, d) the query part of each agent's start embedding.
      glimpse_k, glimpse_v: (H, d/H, N) attention keys (scaled by
        ``1/sqrt(d/H)``) and values.
      logit_k: (N, d) compatibility keys of the raw attention output (scaled by
        ``1/sqrt(d)``).
    """

    q_const: jax.Array
    q_first: jax.Array
    q_last: jax.Array
    q_own: jax.Array
    q_start: jax.Array
    glimpse_k: jax.Array
    glimpse_v: jax.Array
    logit_k: jax.Array


class AreaDecoder(nn.Module):
    """Network I. ``fold`` once per call, ``tables`` once per instance,
    :func:`area_logits` once per decision."""

    d: int
    heads: int = 8
    clip: float = 10.0
    dynamic: int = 0  # number of per-area dynamic features (0: none)
    free: int = 0  # number of per-area features of the free areas (0: none), after the dynamic ones

    def setup(self):
        w = lambda name: Weights(self.d, use_bias=False, name=name)
        self.w_f = w("W_F")  # context fusion, 6d -> d
        self.w_q = w("W_C1")  # glimpse query
        self.w_k = w("W_A1")  # glimpse keys
        self.w_v = w("W_A2")  # glimpse values
        self.w_o = w("W_O1")  # multi-head output projection
        self.w_logit_q = w("W_Q1")
        self.w_logit_k = w("W_K1")
        init = nn.initializers.normal(1.0)
        # Stand-ins for parts of the context that do not exist yet.
        self.first_placeholder = self.param("first_placeholder", init, (self.d,))
        self.last_placeholder = self.param("last_placeholder", init, (self.d,))
        self.area_placeholder = self.param("current_area_placeholder", init, (self.d,))
        if self.dynamic:
            # Zero at the start, so adding the features to a trained model changes nothing.
            self.dynamic_embed = self.param("dynamic_embed", nn.initializers.zeros, (self.dynamic, self.d))
        if self.free:
            self.free_embed = self.param("free_embed", nn.initializers.zeros, (self.free, self.d))

    def fold(self) -> AreaFold:
        d = self.d
        q_blocks = (self.w_f(6 * d)[0] @ self.w_q(d)[0]).reshape(6, d, d)
        out = self.w_o(d)[0]
        out_logit = out @ self.w_logit_q(d)[0] @ self.w_logit_k(d)[0].T
        placeholders = jnp.stack([self.first_placeholder, self.last_placeholder, self.area_placeholder])
        embeds = ([self.dynamic_embed] if self.dynamic else []) + ([self.free_embed] if self.free else [])
        dyn_logit = (jnp.concatenate(embeds) @ out_logit.T) / jnp.sqrt(d) if embeds else None
        return AreaFold(q_blocks, out, out_logit, placeholders, dyn_logit)

    def tables(
        self, fold: AreaFold, node_h: jax.Array, area_mask: jax.Array, agent_start_h: jax.Array
    ) -> AreaTables:
        """Tables of one instance: area embeddings (N, d), start embeddings (M, d)."""
        w = area_mask.astype(node_h.dtype)
        graph = (w @ node_h) / jnp.maximum(jnp.sum(w), 1.0)
        row = lambda b, placeholder: jnp.concatenate([node_h, placeholder[None]]) @ fold.q_blocks[b]
        glimpse_k, glimpse_v, logit_k = self.keys(fold, node_h)
        return AreaTables(
            q_const=graph @ fold.q_blocks[0],
            q_first=row(1, fold.placeholders[0]),
            q_last=row(2, fold.placeholders[1]),
            q_own=row(5, fold.placeholders[2]),
            q_start=agent_start_h @ fold.q_blocks[3],
            glimpse_k=glimpse_k,
            glimpse_v=glimpse_v,
            logit_k=logit_k,
        )

    def keys(self, fold: AreaFold, x: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
        """``(glimpse_k, glimpse_v, logit_k)`` of :class:`AreaTables` for area
        embeddings ``x`` (N, d): the static ones, or a decision's
        (:class:`StepEncoder`'s)."""
        n, d, heads = x.shape[0], self.d, self.heads
        # (N, d) -> (H, d/H, N): the step reduces over d/H with N contiguous.
        heads_major = lambda y: y.reshape(n, heads, d // heads).transpose(1, 2, 0)
        return (heads_major(x @ self.w_k(d)[0]) / jnp.sqrt(d // heads), heads_major(x @ self.w_v(d)[0]),
                (x @ fold.out_logit.T) / jnp.sqrt(d))

    def __call__(self):
        """Touch every parameter (init)."""
        return self.fold()


class StepEncoder(nn.Module):
    """Re-encodes the remaining problem at one decision
    (``ModelConfig.step_layers``): ``layers`` pre-norm transformer layers over
    N area tokens and M agent tokens.

    An area's token is its static embedding plus its dynamic features
    (:func:`area_dynamics`) through a (F, d) map; an agent's is an affine map
    of its current position, its home and whether it moves now. Attention
    reads only the free areas and the real agents, so a token sees what is
    left to do and who is where. Returns the areas' new embeddings (N, d) for
    Network I's keys and values, and a (d,) term of the glimpse query from the
    moving agent's token. Every map into the residual stream (the feature and
    agent maps, each layer's output projections, the query term) starts at
    zero: an untrained step encoder returns the static embeddings, so a trained
    model with it added decides exactly as before until it trains.
    """

    d: int
    heads: int
    layers: int
    hidden: int  # feed-forward width

    @nn.compact
    def __call__(
        self, node_h: jax.Array, dynamics: jax.Array, free: jax.Array, position: jax.Array,
        homes: jax.Array, agent: jax.Array, agent_mask: jax.Array,
    ) -> tuple[jax.Array, jax.Array]:
        d, heads = self.d, self.heads
        zeros = nn.initializers.zeros
        n, m = node_h.shape[0], position.shape[0]
        mover = (jnp.arange(m) == agent).astype(node_h.dtype)[:, None]
        areas = node_h + nn.Dense(d, use_bias=False, kernel_init=zeros, name="area_in")(dynamics)
        agents = nn.Dense(d, kernel_init=zeros, name="agent_in")(jnp.concatenate([position, homes, mover], axis=1))
        x = jnp.concatenate([areas, agents])
        keep = jnp.concatenate([free, agent_mask])
        for i in range(self.layers):
            y = nn.LayerNorm(name=f"attn_norm_{i}")(x)
            qkv = nn.Dense(3 * d, use_bias=False, name=f"qkv_{i}")(y).reshape(n + m, 3, heads, d // heads)
            scores = jnp.einsum("ihc,jhc->hij", qkv[:, 0], qkv[:, 1]) / jnp.sqrt(d // heads)
            attn = jax.nn.softmax(jnp.where(keep[None, None], scores, MASKED_LOGIT), axis=-1)
            out = jnp.einsum("hij,jhc->ihc", attn, qkv[:, 2]).reshape(n + m, d)
            x = x + nn.Dense(d, use_bias=False, kernel_init=zeros, name=f"attn_out_{i}")(out)
            y = nn.LayerNorm(name=f"ff_norm_{i}")(x)
            y = jax.nn.relu(nn.Dense(self.hidden, name=f"ff_in_{i}")(y))
            x = x + nn.Dense(d, kernel_init=zeros, name=f"ff_out_{i}")(y)
        query = nn.Dense(d, use_bias=False, kernel_init=zeros, name="query_out")(x[n + agent])
        return x[:n], query


def time_features(finish: jax.Array, agent: jax.Array, agent_mask: jax.Array) -> jax.Array:
    """(2,) the moving agent's finish so far minus the latest and minus the
    mean of the other real agents' (0 with no other): how far it runs ahead."""
    others = agent_mask & (jnp.arange(finish.shape[0]) != agent)
    count = jnp.sum(others.astype(finish.dtype))
    own = finish[agent]
    latest = jnp.where(count > 0, jnp.max(jnp.where(others, finish, -jnp.inf)), own)
    mean = jnp.where(count > 0, jnp.sum(jnp.where(others, finish, 0.0)) / jnp.maximum(count, 1.0), own)
    return jnp.stack([own - latest, own - mean])


def _nearest_other(dist: jax.Array, agent: jax.Array, agent_mask: jax.Array) -> jax.Array:
    """Least of each row of ``dist`` (N, M) over the real agents other than ``agent``."""
    other = agent_mask & (jnp.arange(agent_mask.shape[0]) != agent)
    return jnp.min(jnp.where(other[None], dist, _NO_OTHER ** 2), axis=1)


def _relative(own: jax.Array, other: jax.Array) -> list[jax.Array]:
    return [own, other, jax.nn.relu(own - other), (own <= other).astype(own.dtype)]


def _squared_distances(points: jax.Array, others: jax.Array) -> jax.Array:
    # |c - p|^2 = |c|^2 - 2 c.p + |p|^2: one small matmul instead of (N, M, 2) differences.
    d2 = jnp.sum(points ** 2, axis=1)[:, None] - 2.0 * points @ others.T + jnp.sum(others ** 2, axis=1)[None]
    return jnp.maximum(d2, 0.0)


def home_dynamics(centers: jax.Array, agents: jax.Array, agent_mask: jax.Array) -> jax.Array:
    """(M, N, 4) the fixed half of :func:`area_dynamics` for each moving agent:
    distance from every area's centre to the agent's home, the least distance
    to another agent's home, how much farther the agent's is (0 if it is the
    nearest), and 1 where it is the nearest."""
    d2 = _squared_distances(centers, agents)

    def one(a):
        return jnp.stack(_relative(jnp.sqrt(d2[:, a]), jnp.sqrt(_nearest_other(d2, a, agent_mask))), axis=1)

    return jax.vmap(one)(jnp.arange(agents.shape[0]))


def area_dynamics(
    centers: jax.Array, homes: jax.Array, position: jax.Array, agent: jax.Array,
    agent_mask: jax.Array,
) -> jax.Array:
    """(N, :data:`NUM_DYNAMIC`) features of every area at one decision: what
    the moving agent ``agent`` can know of the other agents.

    Columns 0-3 as :func:`home_dynamics` but for the agents' current positions
    ``position`` (M, 2); columns 4-7 are ``homes[agent]`` (``homes``: the
    output of :func:`home_dynamics`). With one agent, the "other" distance is
    2, beyond any on the unit map.
    """
    d2 = _squared_distances(centers, position)
    own, other = jnp.sqrt(d2[:, agent]), jnp.sqrt(_nearest_other(d2, agent, agent_mask))
    return jnp.concatenate([jnp.stack(_relative(own, other), axis=1), homes[agent]], axis=1)


def free_dynamics(
    centers: jax.Array, neighbours: jax.Array, neighbour_dist: jax.Array, free: jax.Array
) -> jax.Array:
    """(N, :data:`NUM_FREE`) features of every area at one decision: what is
    left around it. The share of its nearest real areas (``neighbours`` (N, k),
    ``neighbour_dist`` (N, k), ``inf`` past the real ones) still free, the
    distance to the nearest of them that is free (2, beyond any on the unit
    map, when none is), and the distance to the centroid of the free areas
    (``free`` (N,); 0 when none is)."""
    real = jnp.isfinite(neighbour_dist)
    near_free = free[neighbours] & real
    share = jnp.sum(near_free, axis=1) / jnp.maximum(jnp.sum(real, axis=1), 1)
    nearest = jnp.min(jnp.where(near_free, neighbour_dist, _NO_OTHER), axis=1)
    centroid, count = problem.free_centroid(centers, free)
    to_centroid = jnp.where(count > 0, jnp.linalg.norm(centers - centroid, axis=1), 0.0)
    return jnp.stack([share.astype(centers.dtype), nearest, to_centroid], axis=1)


def area_logits(
    tables: AreaTables, query: jax.Array, mask: jax.Array, clip: float,
    fold: AreaFold | None = None, dynamics: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Network I for one decision: ``(logits (N,), raw attention output (d,))``.

    ``query`` (d,): the glimpse query (sum of table rows and the current agent's
    part); ``mask`` (N,): the areas it may take (for both attention and logits).
    The glimpse of the paper is ``raw @ AreaFold.out``. ``dynamics`` (N, F):
    per-area features added to the area embeddings in the compatibility keys
    only (``h_i + f_i E``, with ``E`` = ``dynamic_embed``; the glimpse keys and
    values stay static, which halves the features' cost), computed without
    forming the (N, d) sum.
    """
    heads, dh, _ = tables.glimpse_k.shape
    q = query.reshape(heads, dh)
    scores = jnp.einsum("hc,hcn->hn", q, tables.glimpse_k)
    scores = jnp.where(mask[None], scores, MASKED_LOGIT)
    attn = jax.nn.softmax(scores, axis=-1)
    raw = jnp.einsum("hn,hcn->hc", attn, tables.glimpse_v).reshape(heads * dh)
    compat = tables.logit_k @ raw
    if dynamics is not None:
        compat = compat + dynamics @ (fold.dyn_logit @ raw)
    return jnp.where(mask, clip * jnp.tanh(compat), MASKED_LOGIT), raw


def unit(v: jax.Array) -> jax.Array:
    """``v / |v|`` (zero stays zero)."""
    return v / (jnp.linalg.norm(v, axis=-1, keepdims=True) + 1e-9)


@struct.dataclass
class PointFold:
    """Networks II/III multiplied out: the logits of candidates ``P`` (p, 2)
    for a query point ``x`` (2,) are ``clip tanh(s (P C pbar + P c + delta.pbar +
    eps + ctx))``, ``pbar = softmax(s (P A x + P a)) @ P``, ``s = 1/sqrt(d)``.

    ``context`` (E + 2, 2), when the network has a context: ``W_X W_R^T``; the
    bilinear term is ``rel_i . ([context, dir_q] @ context)``.
    """

    A: jax.Array
    a: jax.Array
    C: jax.Array
    c: jax.Array
    delta: jax.Array
    eps: jax.Array
    context: jax.Array | None


class PointDecoder(nn.Module):
    """Networks II/III: logits of ``points`` (P, 2) given a ``query`` point (2,).

    As in the paper, the query, keys, values and compatibility keys are affine
    maps of the raw coordinates (``W_C``, ``W_1``, ``W_2``, ``W_K`` in R^{d x 2});
    the single-head attention output goes through ``W_O`` and ``W_Q`` (d x d).
    Because the inputs are points in the plane, the whole network is a few
    2 x 2 matrices once multiplied out (:class:`PointFold`).

    ``context_size`` > 0 (``ModelConfig.mode_context``, not in the paper): a
    decision-context vector of that size. In the paper's form the logits are
    affine in the raw candidate coordinates, which differ by only an area's
    size, and the query acts only through attention over those nearly coincident
    candidates, so the choice hardly depends on where the agent is or goes. With
    a context, a bilinear term ``W_R(rel_i) . W_X([context, dir_q])`` is added to
    each logit's argument: ``rel_i`` the candidate's offset from the candidates'
    mean (scaled to unit size), ``dir_q`` the unit direction from that mean to
    the query. ``W_X`` starts at zero, so adding it to a trained model changes
    nothing.
    """

    d: int = 128
    clip: float = 10.0
    context_size: int = 0

    def setup(self):
        w = lambda name, bias=True, **kw: Weights(self.d, use_bias=bias, name=name, **kw)
        self.w_c, self.w_1, self.w_2 = w("W_C"), w("W_1"), w("W_2")
        self.w_o = w("W_O", False)
        self.w_k, self.w_q = w("W_K"), w("W_Q", False)
        if self.context_size:
            self.w_x = w("W_X", False, kernel_init=nn.initializers.zeros)
            self.w_r = w("W_R", False)

    def fold(self) -> PointFold:
        d = self.d
        (kc, bc), (k1, b1), (k2, b2) = self.w_c(2), self.w_1(2), self.w_2(2)
        ko, _ = self.w_o(d)
        (kk, bk), (kq, _) = self.w_k(2), self.w_q(d)
        g = k2 @ ko @ kq  # (2, d): attention-weighted point -> W_Q glimpse
        g0 = b2 @ ko @ kq
        context = None
        if self.context_size:
            context = self.w_x(self.context_size + 2)[0] @ self.w_r(2)[0].T
        # The attention scores' terms that do not depend on the candidate
        # (b_1 . q) cancel in the softmax.
        return PointFold(
            A=k1 @ kc.T, a=k1 @ bc, C=kk @ g.T, c=kk @ g0, delta=g @ bk, eps=bk @ g0, context=context,
        )

    def __call__(self):
        """Touch every parameter (init)."""
        return self.fold()


def point_logits(
    fold: PointFold, query: jax.Array, points: jax.Array, d: int, clip: float,
    context_part: jax.Array | None = None,
) -> jax.Array:
    """Logits (P,) of ``points`` (P, 2) for ``query`` (2,).

    ``context_part`` (2,): the context vector times ``fold.context`` without the
    query direction's rows (they are added here); None: no context term.
    """
    s = 1.0 / jnp.sqrt(d)
    attn = jax.nn.softmax(s * (points @ (fold.A @ query) + points @ fold.a))
    pbar = attn @ points
    compat = points @ (fold.C @ pbar) + points @ fold.c + fold.delta @ pbar + fold.eps
    if context_part is not None:
        centre = jnp.mean(points, axis=0)
        rel = points - centre
        rel = rel / (jnp.max(jnp.linalg.norm(rel, axis=-1)) + 1e-9)
        direction = unit(query - centre) @ fold.context[-2:]
        compat = compat + rel @ (context_part + direction)
    return clip * jnp.tanh(s * compat)

