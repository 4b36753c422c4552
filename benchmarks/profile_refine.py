"""Where a search budget goes: the parts of a search round, the decoders, the kicks and the clock.

    taskset -c 0 python benchmarks/profile_refine.py [--sizes 5x40,8x72,12x120,20x400] [--count 8]

Each part is its own jitted program, run on one map at a time (as
``refine`` runs on CPU, ``chunk=1``), on ``count`` test-set maps of each
size (``generator.generate_batch`` with ``PRNGKey(0)`` for sizes no test
set has), from the greedy plan's orders after 3 search rounds (routes
mid-descent). Prints milliseconds per map, the fastest of 5 runs over the
maps: the decoders (``greedy``, ``augment:8``, with optimal modes), the
search's per-map inputs (``search.search_inputs``, once per map), and of
one round: the per-route pricing tables, the intra-route candidates, the
exchanges (with their insertion tables), the segment exchanges, the pick
and the applies (the round, less the parts before it), then a kick
(``perturb``, and a ruin and recreate of 5 routes), the closing modes (``refine_modes``), and the host clock's
cost per round in ``refine_within`` (its rounds against ``refine``'s at
the same work). The rounds a 50 core-ms and a 0.5 core-s budget afford
follow from these.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import timed  # noqa: E402

from armata_jax import generator, inference, io, pipeline  # noqa: E402
from armata_jax.refine import mode_dp, moves, ruin, search  # noqa: E402

# refine's defaults.
KNOBS = {k: search._KNOBS[k] for k in ("window", "neighbours", "pool", "segments", "focus", "string")}


def _maps(m: int, n: int, count: int):
    path = Path("data") / f"test_m{m}_n{n}.npz"
    if path.exists():
        return jax.tree.map(lambda x: x[:count], io.load_instances(str(path)))
    return generator.generate_batch(jax.random.PRNGKey(0), m, n, count)


def _search_jit(fn):
    """``jax.jit`` as the search's program compiles (``search.SEARCH_COMPILER_OPTIONS``)."""
    return jax.jit(fn, compiler_options=search.SEARCH_COMPILER_OPTIONS)


def _setup(inst, sol, route_len):
    """The search's per-map arrays (``search.search_inputs`` at the default knobs), with a
    whole-plan round's pair lists."""
    x = search.search_inputs(inst, sol, route_len, KNOBS["neighbours"], KNOBS["segments"])
    return x.geom, x.routes, x.lengths, x.centre_d, x.near_pairs, x.partner_pairs


def _per_map(fn, *batched, repeats: int = 5) -> float:
    """Milliseconds per map of jitted ``fn`` called on each map in turn (the fastest of ``repeats`` passes)."""
    count = jax.tree.leaves(batched)[0].shape[0]
    items = [jax.tree.map(lambda x: x[i], batched) for i in range(count)]
    jax.block_until_ready(fn(*items[0]))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        for item in items:
            jax.block_until_ready(fn(*item))
        best = min(best, time.perf_counter() - start)
    return best / count * 1e3


def profile(m: int, n: int, count: int) -> dict[str, float]:
    insts = _maps(m, n, count)
    route_len = pipeline._route_length(insts)
    model = inference.shipped(insts.objective)
    out: dict[str, float] = {}
    for name in ("greedy", "augment:8"):
        solved = pipeline.solve(name, insts, model=model, threads=1, compile_apart=True)
        out[f"decode {name}"] = float(np.mean(solved.seconds)) * 1e3
        if name == "greedy":
            greedy = solved.solution
    table = moves.move_table(route_len, KNOBS["window"])
    pool = max(1, min(KNOBS["pool"], n))

    @_search_jit
    def start(inst, sol):  # mid-descent routes: 3 rounds in
        geom, routes, lengths, centre_d, near, partners = _setup(inst, sol, route_len)
        for _ in range(3):
            routes, _ = search._search_round(geom, inst, routes, lengths, centre_d, near, table, pool, partners)
        return routes

    mid = jax.vmap(lambda i, s: start(i, s))(insts, greedy)

    def tabs_of(geom, inst, routes, lengths):
        return jax.vmap(moves.route_tables, (None, 0, None, 0, 0, 0))(
            geom, inst.agents, inst.return_to_start, routes, lengths, inst.homes)

    def stage(upto: str):
        @_search_jit
        def run(inst, sol, routes):
            geom, _, lengths, centre_d, near, partners = _setup(inst, sol, route_len)
            # Every stage returns the per-map inputs too, so each computes them (the setup) once.
            inputs = (lengths, centre_d, near, partners)
            if upto == "setup":
                return inputs
            tabs = tabs_of(geom, inst, routes, lengths)
            if upto == "tables":
                return inputs, tabs.cost
            if upto == "intra":
                return inputs, jax.vmap(lambda t, length: moves.intra_costs(t, table, length))(tabs, lengths)
            if upto == "exchanges":
                return inputs, moves.exchanges(geom, tabs, routes, lengths, centre_d, near, pool).gain
            if upto == "segments":
                return inputs, moves.segment_exchanges(tabs, routes, lengths, partners,
                                                       num_areas=inst.centers.shape[0]).gain
            return inputs, search._search_round(geom, inst, routes, lengths, centre_d, near, table, pool,
                                                partners)[0]
        return run

    t = {k: _per_map(stage(k), insts, greedy, mid) for k in ("setup", "tables", "intra", "exchanges", "segments",
                                                           "round")}
    out["search inputs (once per map)"] = t["setup"]
    out["round: tables"] = t["tables"] - t["setup"]
    out["round: intra-route candidates"] = t["intra"] - t["tables"]
    out["round: exchanges"] = t["exchanges"] - t["tables"]
    out["round: segment exchanges"] = t["segments"] - t["tables"]
    out["round: pick and apply"] = t["round"] - t["setup"] - sum(
        out[k] for k in ("round: tables", "round: intra-route candidates", "round: exchanges",
                         "round: segment exchanges"))
    out["round (one, whole)"] = t["round"] - t["setup"]

    key = jax.random.PRNGKey(0)

    def kick(ruined: bool):
        @_search_jit
        def run(inst, sol, routes):
            _, _, lengths, centre_d, near, partners = _setup(inst, sol, route_len)
            inputs = (lengths, centre_d, near, partners)
            if ruined:
                return inputs, ruin.ruin_recreate(inst, routes, lengths, centre_d, key, min(KNOBS["focus"], m),
                                                  KNOBS["string"])
            return inputs, search.perturb(routes, lengths, inst.num_agents, key)
        return run

    out["kick (perturb)"] = _per_map(kick(False), insts, greedy, mid) - t["setup"]
    out["kick (ruin and recreate)"] = _per_map(kick(True), insts, greedy, mid) - t["setup"]
    modes = jax.jit(lambda i, s: mode_dp.refine_modes_one(i, s, route_len))
    out["closing modes"] = _per_map(modes, insts, greedy)

    # The clock: refine_within at a far deadline does refine's rounds (kicks make them many); the
    # rounds are estimated as refine's time over one round's.
    kicks = 5
    plain = timed(lambda: search.refine(insts, greedy, 10, kicks=kicks, kick_rounds=10, threads=1), repeats=2)
    within = timed(lambda: search.refine_within(insts, greedy, 1e6, 10, max_kicks=kicks, kick_rounds=10,
                                                threads=1), repeats=2)
    rounds = plain.seconds / count * 1e3 / out["round (one, whole)"]
    out["clock per round (refine_within less refine)"] = (within.seconds - plain.seconds) / count / rounds * 1e3
    out["rounds per kick (estimated)"] = rounds / (kicks + 1)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="5x40,8x72,12x120,20x400")
    parser.add_argument("--count", type=int, default=8)
    args = parser.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}; ms per map, {args.count} maps per size")
    rows = {}
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.sizes.split(",")]
    for m, n in sizes:
        rows[(m, n)] = profile(m, n, args.count)
        print(f"({m}, {n}): " + ", ".join(f"{k} {v:.3g}" for k, v in rows[(m, n)].items()), flush=True)
    names = list(next(iter(rows.values())))
    print("| part | " + " | ".join(f"({m}, {n})" for m, n in sizes) + " |")
    print("|---|" + "---:|" * len(sizes))
    for name in names:
        print(f"| {name} | " + " | ".join(f"{rows[s][name]:.3g}" for s in sizes) + " |")
    for budget in (0.05, 0.5):
        line = []
        for s in sizes:
            r = rows[s]
            per_round = r["round (one, whole)"] + max(r["clock per round (refine_within less refine)"], 0.0)
            rest = budget * 1e3 - r["decode greedy"] - r["closing modes"]
            line.append(f"{max(rest, 0.0) / per_round:.0f}")
        print(f"rounds in {budget:g} core-s after greedy: " + ", ".join(line))


if __name__ == "__main__":
    main()
