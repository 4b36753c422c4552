"""Random instances of PROBLEM.md ("Random instances"), as pure JAX functions of a key.

Areas are placed one after another: ``r ~ U[0.01, 0.03]``, centre ``c ~ U[r, 1 - r]``
per axis, and the whole square (``r`` and centre) is redrawn while it leaves the
unit square or intersects a square already placed, with closed intervals
(``|dx| <= r_i + r_j`` and ``|dy| <= r_i + r_j``). Then agents are placed, uniform
in ``[0, 1)²``, redrawn while inside a square (closed: ``|dx| <= r`` and
``|dy| <= r``) or closer than ``1e-6`` to an agent already placed. All tests are
done in float32, the dtype of the arrays produced.

Draw ``j`` of item ``i`` uses ``fold_in(fold_in(fold_in(key, kind), i), j)``
(``kind`` 0 for areas, 1 for agents), so an instance depends only on the key and
``(m, n)``. An item that is still rejected after :data:`MAX_TRIES` draws makes
the instance invalid; :func:`generate_with_status` reports it and
:func:`generate_batch` raises.

Clustered maps (``clusters=K > 0``, not the paper's distribution: a harder
layout for evaluation, where areas crowd together and gaps lie between the
crowds). ``K`` cluster centres are drawn uniform in
``[CLUSTER_MARGIN, 1 - CLUSTER_MARGIN]²`` (centre ``k`` from
``fold_in(fold_in(key, 2), k)``). Each draw of a square picks a cluster
uniformly and its centre from an isotropic normal about that cluster's centre
(standard deviation :data:`CLUSTER_SPREAD`); ``r`` and the rejection rules are
as above, so the squares still lie in the map and do not intersect. Agents are
placed as above, uniform over the map. ``clusters=0`` is the paper's
distribution, draw for draw.

Test sets (1280 instances each, ``swath=0.01``, ``return_to_start=True``), seed
``1000*m + n``, instance ``b`` generated from ``jax.random.split(PRNGKey(seed), 1280)[b]``:

==========  ===  ===  =====
name        m    n    seed
==========  ===  ===  =====
m4_n24      4    24   4024
m5_n40      5    40   5040
m8_n72      8    72   8072
m12_n120    12   120  12120
m12_n180    12   180  12180
==========  ===  ===  =====
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
from jax import lax

from armata_jax import checks
from armata_jax.problem import DEFAULT_SWATH, PAD_CENTER, PAD_HALF_SIZE, Instance

MIN_HALF_SIZE = 0.01
MAX_HALF_SIZE = 0.03
MIN_AGENT_SEPARATION = 1e-6
# Dense maps accept a square with probability well above 1e-3, so only a
# pathological (m, n) ever gets near this; it exists so a loop cannot hang.
MAX_TRIES = 100_000
# Candidates drawn per while-loop iteration. Draw j always uses the same key
# and the first accepted draw wins, so the result does not depend on this
# value; larger chunks only mean fewer (batch-synchronised) loop iterations.
_CHUNK = 8

_AREA_STREAM = 0
_AGENT_STREAM = 1
_CLUSTER_STREAM = 2
# Clustered maps: the spread of a crowd, and how far its centre keeps from
# the map's edge (so most of a crowd lies in the map).
CLUSTER_SPREAD = 0.07
CLUSTER_MARGIN = 0.15
_DTYPE = jnp.float32


def _first_accepted(item_key: jax.Array, propose, accept):
    """Rejection-sample one item: the first draw ``j`` with ``accept(propose(key_j))``.

    ``propose`` maps a key to a pytree of float32 arrays, ``accept`` that pytree to a
    bool. Returns ``(value, found)``; ``found`` is False after ``MAX_TRIES`` draws.
    """
    propose_many = jax.vmap(lambda j: propose(jax.random.fold_in(item_key, j)))
    accept_many = jax.vmap(accept)
    shape = jax.eval_shape(propose, item_key)
    init_value = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shape)

    def cond(state):
        start, found, _ = state
        return jnp.logical_not(found) & (start < MAX_TRIES)

    def body(state):
        start, _, _ = state
        draws = start + jnp.arange(_CHUNK, dtype=jnp.int32)
        candidates = propose_many(draws)
        ok = accept_many(candidates) & (draws < MAX_TRIES)
        first = jnp.argmax(ok)  # lowest index among accepted draws
        value = jax.tree.map(lambda c: c[first], candidates)
        return start + _CHUNK, jnp.any(ok), value

    init = (jnp.zeros((), jnp.int32), jnp.zeros((), bool), init_value)
    _, found, value = lax.while_loop(cond, body, init)
    return value, found


def cluster_centres(key: jax.Array, clusters: int) -> jax.Array:
    """The ``(clusters, 2)`` crowd centres of a clustered map drawn from ``key``."""
    stream = jax.random.fold_in(key, _CLUSTER_STREAM)
    u = jax.vmap(lambda k: jax.random.uniform(jax.random.fold_in(stream, k), (2,), _DTYPE))(
        jnp.arange(clusters))
    return CLUSTER_MARGIN + (1.0 - 2.0 * CLUSTER_MARGIN) * u


def _place_areas(key: jax.Array, num_areas: int, num_real=None, avoid=None, avoid_mask=None,
                 clusters: int = 0):
    """(centers (n, 2), half_sizes (n,), ok) placed sequentially by rejection.

    With ``num_real`` (traced), only the first ``num_real`` are placed; the rest
    stay zero. With ``avoid`` (k, 2), a square must not contain (closed) any of
    those points where ``avoid_mask`` holds. With ``clusters`` (static) > 0,
    centres are drawn about that many crowd centres (the module's docstring).
    """
    stream = jax.random.fold_in(key, _AREA_STREAM)
    index = jnp.arange(num_areas)

    if clusters:
        crowds = cluster_centres(key, clusters)

        def propose(k):
            size_key, pick_key, place_key = jax.random.split(k, 3)
            r = jax.random.uniform(size_key, (), _DTYPE, MIN_HALF_SIZE, MAX_HALF_SIZE)
            crowd = crowds[jax.random.randint(pick_key, (), 0, clusters)]
            c = crowd + CLUSTER_SPREAD * jax.random.normal(place_key, (2,), _DTYPE)
            return c, r
    else:
        def propose(k):
            u = jax.random.uniform(k, (3,), _DTYPE)
            r = MIN_HALF_SIZE + (MAX_HALF_SIZE - MIN_HALF_SIZE) * u[0]
            c = r + (1.0 - 2.0 * r) * u[1:]
            return c, r

    def step(i, carry):
        centers, half_sizes, ok = carry

        def accept(square):
            c, r = square
            # Rounding of c = r + (1 - 2r) u can push an edge past 1 by an ulp.
            inside_map = jnp.all(c - r >= 0.0) & jnp.all(c + r <= 1.0)
            reach = r + half_sizes
            overlap = jnp.all(jnp.abs(c - centers) <= reach[:, None], axis=-1)
            ok = inside_map & ~jnp.any(overlap & (index < i))
            if avoid is not None:
                covers = jnp.all(jnp.abs(avoid - c) <= r, axis=-1) & avoid_mask
                ok = ok & ~jnp.any(covers)
            return ok

        (c, r), found = _first_accepted(jax.random.fold_in(stream, i), propose, accept)
        return centers.at[i].set(c), half_sizes.at[i].set(r), ok & found

    init = (
        jnp.zeros((num_areas, 2), _DTYPE),
        jnp.zeros((num_areas,), _DTYPE),
        jnp.ones((), bool),
    )
    return lax.fori_loop(0, num_areas if num_real is None else num_real, step, init)


def _place_agents(
    key: jax.Array,
    num_agents: int,
    centers: jax.Array,
    half_sizes: jax.Array,
    num_real=None,
    real_areas=None,
):
    """(agents (m, 2), ok) placed sequentially by rejection, outside every square.

    With ``num_real``/``real_areas`` only the first ``num_real`` agents are placed,
    avoiding only the squares where ``real_areas`` holds.
    """
    if real_areas is None:
        real_areas = jnp.ones(half_sizes.shape, bool)
    stream = jax.random.fold_in(key, _AGENT_STREAM)
    index = jnp.arange(num_agents)
    min_sq = jnp.asarray(MIN_AGENT_SEPARATION**2, _DTYPE)

    def propose(k):
        return jax.random.uniform(k, (2,), _DTYPE)

    def step(a, carry):
        agents, ok = carry

        def accept(p):
            in_square = jnp.all(jnp.abs(p - centers) <= half_sizes[:, None], axis=-1) & real_areas
            too_close = jnp.sum(jnp.square(p - agents), axis=-1) < min_sq
            return ~jnp.any(in_square) & ~jnp.any(too_close & (index < a))

        p, found = _first_accepted(jax.random.fold_in(stream, a), propose, accept)
        return agents.at[a].set(p), ok & found

    init = (jnp.zeros((num_agents, 2), _DTYPE), jnp.ones((), bool))
    return lax.fori_loop(0, num_agents if num_real is None else num_real, step, init)


# Homes drawn apart from the starts use their own stream of the map's key.
_HOME_STREAM = 7


def place_homes(key: jax.Array, instance: Instance, apart) -> tuple[jax.Array, jax.Array]:
    """``(homes (M, 2), ok)`` for one (padded) map: where ``apart`` (a () bool,
    traced), homes drawn as the starts are (outside every real square, apart
    from each other) from their own stream of ``key``; else the starts."""
    drawn, ok = _place_agents(jax.random.fold_in(key, _HOME_STREAM), instance.agents.shape[0],
                              instance.centers, instance.half_sizes,
                              jnp.sum(instance.agent_mask.astype(jnp.int32)), instance.area_mask)
    homes = jnp.where(apart & instance.agent_mask[:, None], drawn, instance.agents)
    return homes, ok | ~apart


def _check_int(name: str, value, minimum: int = 1) -> int:
    return checks.int_at_least(name, value, minimum)


def _check_swath(swath) -> float:
    try:
        value = float(swath)
    except (TypeError, ValueError):
        raise ValueError(f"swath must be a positive number, got {swath!r}") from None
    if not value > 0.0 or value == float("inf"):
        raise ValueError(f"swath must be positive and finite, got {swath!r}")
    return value


def generate_with_status(
    key: jax.Array,
    num_agents: int,
    num_areas: int,
    swath=DEFAULT_SWATH,
    return_to_start=True,
    clusters: int = 0,
) -> tuple[Instance, jax.Array]:
    """Like :func:`generate`, plus a () bool that is False if some item ran out of tries."""
    num_agents = _check_int("num_agents", num_agents)
    num_areas = _check_int("num_areas", num_areas)
    clusters = _check_int("clusters", clusters, 0)
    centers, half_sizes, areas_ok = _place_areas(key, num_areas, clusters=clusters)
    agents, agents_ok = _place_agents(key, num_agents, centers, half_sizes)
    instance = Instance(
        agents=agents,
        homes=agents,
        centers=centers,
        half_sizes=half_sizes,
        swath=jnp.asarray(swath, _DTYPE),
        return_to_start=jnp.asarray(return_to_start, bool),
        area_mask=jnp.ones((num_areas,), bool),
        ready=jnp.zeros((num_agents,), _DTYPE),
        agent_mask=jnp.ones((num_agents,), bool),
    )
    return instance, areas_ok & agents_ok


def generate(
    key: jax.Array,
    num_agents: int,
    num_areas: int,
    swath=DEFAULT_SWATH,
    return_to_start=True,
    clusters: int = 0,
) -> Instance:
    """One random unpadded instance with ``num_agents`` agents and ``num_areas`` areas
    (``clusters`` > 0: a clustered map, see the module's docstring).

    Pure in ``key``; jit with ``num_agents``/``num_areas``/``clusters`` static,
    vmap over keys. Does not report exhausted tries; use
    :func:`generate_with_status` or :func:`generate_batch` for that.
    """
    return generate_with_status(key, num_agents, num_areas, swath, return_to_start, clusters)[0]


def generate_padded(
    key: jax.Array,
    num_agents: jax.Array,
    num_areas: jax.Array,
    max_agents: int,
    max_areas: int,
    swath=DEFAULT_SWATH,
    return_to_start=True,
    fixed_agents: jax.Array | None = None,
    homes_apart: jax.Array | None = None,
) -> tuple[Instance, jax.Array]:
    """A random instance of traced size ``(num_agents, num_areas)`` padded to the static
    ``(max_agents, max_areas)``, and its success flag.

    ``homes_apart`` (a () bool, traced; None: False): homes drawn apart from
    the starts (:func:`place_homes`), else homes at the starts.

    Its real part equals ``generate(key, num_agents, num_areas)``, so one compiled
    program draws every training size. Padding follows
    :func:`armata_jax.problem.pad_instance`.

    ``fixed_agents`` (max_agents, 2): use these start positions instead (the
    paper's fixed-starts ablation); squares are then redrawn while they contain
    one of them, instead of agents being redrawn.
    """
    agent_mask = jnp.arange(max_agents) < num_agents
    area_mask = jnp.arange(max_areas) < num_areas
    centers, half_sizes, areas_ok = _place_areas(
        key, max_areas, num_areas, fixed_agents, agent_mask
    )
    if fixed_agents is None:
        agents, agents_ok = _place_agents(
            key, max_agents, centers, half_sizes, num_agents, area_mask
        )
    else:
        agents, agents_ok = jnp.where(agent_mask[:, None], fixed_agents, 0.0), True
    instance = Instance(
        agents=agents,
        homes=agents,
        centers=jnp.where(area_mask[:, None], centers, PAD_CENTER),
        half_sizes=jnp.where(area_mask, half_sizes, PAD_HALF_SIZE),
        swath=jnp.asarray(swath, _DTYPE),
        return_to_start=jnp.asarray(return_to_start, bool),
        area_mask=area_mask,
        agent_mask=agent_mask,
        ready=jnp.zeros((max_agents,), _DTYPE),
    )
    if homes_apart is None:
        return instance, areas_ok & agents_ok
    homes, homes_ok = place_homes(key, instance, jnp.asarray(homes_apart, bool))
    return instance.replace(homes=homes), areas_ok & agents_ok & homes_ok


@functools.partial(jax.jit, static_argnames=("num_agents", "num_areas", "clusters"))
def _generate_from_keys(keys, swath, return_to_start, *, num_agents, num_areas, clusters):
    return jax.vmap(
        lambda k: generate_with_status(k, num_agents, num_areas, swath, return_to_start, clusters)
    )(keys)


def _batch_from_keys(keys, num_agents, num_areas, swath, return_to_start, clusters=0) -> Instance:
    instances, ok = _generate_from_keys(
        keys,
        jnp.asarray(swath, _DTYPE),
        jnp.asarray(return_to_start, bool),
        num_agents=num_agents,
        num_areas=num_areas,
        clusters=clusters,
    )
    if not bool(jnp.all(ok)):
        failed = int(jnp.sum(~ok))
        raise RuntimeError(
            f"instance generation failed for {failed} of {ok.shape[0]} instances with "
            f"m={num_agents}, n={num_areas}: an area or agent was rejected {MAX_TRIES} "
            "times in a row (the map is too crowded)"
        )
    return instances


def generate_batch(
    key: jax.Array,
    num_agents: int,
    num_areas: int,
    count: int,
    swath=DEFAULT_SWATH,
    return_to_start=True,
    clusters: int = 0,
) -> Instance:
    """``count`` instances (leading batch axis), instance ``b`` from ``split(key, count)[b]``
    (``clusters`` > 0: clustered maps, see the module's docstring).

    Raises ``ValueError`` on bad arguments and ``RuntimeError`` if any instance
    ran out of tries.
    """
    num_agents = _check_int("num_agents", num_agents)
    num_areas = _check_int("num_areas", num_areas)
    count = _check_int("count", count)
    swath = _check_swath(swath)
    clusters = _check_int("clusters", clusters, 0)
    keys = jax.random.split(key, count)
    return _batch_from_keys(keys, num_agents, num_areas, swath, bool(return_to_start), clusters)


@dataclasses.dataclass(frozen=True)
class TestSet:
    """A fixed evaluation set: ``count`` instances of ``(num_agents, num_areas)`` from ``seed``."""

    __test__ = False  # not a pytest test class despite the name

    name: str
    num_agents: int
    num_areas: int
    seed: int
    count: int = 1280


def _test_set(m: int, n: int) -> TestSet:
    return TestSet(name=f"m{m}_n{n}", num_agents=m, num_areas=n, seed=1000 * m + n)


TEST_SETS: dict[str, TestSet] = {
    s.name: s for s in (_test_set(4, 24), _test_set(5, 40), _test_set(8, 72),
                        _test_set(12, 120), _test_set(12, 180))
}


def make_test_set(name: str, count: int | None = None) -> Instance:
    """The test set ``name`` (a key of :data:`TEST_SETS`), ``swath=0.01``, ``return_to_start=True``.

    ``count`` (optional, ``1 <= count <= 1280``) returns only the first ``count``
    instances of the set, identical to those of the full set (for quick tests).
    """
    if name not in TEST_SETS:
        raise ValueError(f"unknown test set {name!r}; valid names: {', '.join(TEST_SETS)}")
    spec = TEST_SETS[name]
    if count is None:
        count = spec.count
    count = _check_int("count", count)
    if count > spec.count:
        raise ValueError(f"count must be <= {spec.count} for test set {name!r}, got {count}")
    keys = jax.random.split(jax.random.PRNGKey(spec.seed), spec.count)[:count]
    return _batch_from_keys(keys, spec.num_agents, spec.num_areas, DEFAULT_SWATH, True)
