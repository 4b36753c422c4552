"""Search variants at equal core time: the same start, the same budget per map, one core.

    taskset -c 0 python benchmarks/refine_ablation.py --sets m5_n40,m8_n72,m12_n120 --budgets 0.05,0.5 \
        --variants "default;neighbours=8,segments=4" [--start greedy] [--count 32] [--reference runs/abl/pyvrp10_{set}.npz]

For each set (the first ``count`` maps of ``data/test_SET.npz``, see
``armata testsets``; ``gen:MxN``: ``count`` generated maps; ``open:MxN``: open tours;
``clustered:MxN``: clustered maps, 3 crowds), decodes the start once (``pipeline.solve``, one host
thread, compiled apart), then runs each variant's ``refine.refine_within``
on one host thread with what is left of each budget after the decoding
(``S - decoding's core-s per map``, times the maps), its program compiled
first. A variant is ``default`` or comma-separated ``knob=value`` pairs of
``refine_within`` (``window``, ``neighbours``, ``pool``, ``segments``,
``kick``, ``accept``, ...). Prints each variant's mean cost (``--objective makespan``: mean makespan) and, with a
``--reference`` file per set (an ``.npz`` with ``cost (B,)`` of the same
maps, ``{set}`` filled in), the gap of the means to it.
"""

from __future__ import annotations

import argparse
import time

import jax
import numpy as np

from armata_jax import generator, inference, io, pipeline, problem, refine


def _value(text: str):
    for kind in (int, float):
        try:
            return kind(text)
        except ValueError:
            pass
    return text


def parse_variant(text: str) -> dict:
    if text.strip() == "default":
        return {}
    return {k.strip(): _value(v.strip()) for k, v in (pair.split("=") for pair in text.split(","))}


def load(name: str, count: int):
    """The first ``count`` maps of test set ``name``, or for ``gen:MxN``, ``count`` maps
    of ``generator.generate_batch`` with ``PRNGKey(0)`` (``open:MxN``: the same, open tours;
    ``clustered:MxN``: ``clusters=3``)."""
    kind, _, size = name.partition(":")
    if kind in ("gen", "open", "clustered"):
        m, n = (int(v) for v in size.split("x"))
        return generator.generate_batch(jax.random.PRNGKey(0), m, n, count, return_to_start=kind != "open",
                                        clusters=3 if kind == "clustered" else 0)
    return jax.tree.map(lambda x: x[:count], io.load_instances(f"data/test_{name}.npz"))


def budgeted(insts, solution, decode: float, budget: float, route_len: int, **knobs):
    """``refine.refine_within`` on one host thread with what is left of ``budget``
    core-seconds per map after ``decode`` (the start's core-seconds per map):
    ``(solution, kicks per map, core-seconds per map spent, decoding included)``."""
    count = insts.half_sizes.shape[0]
    began = time.perf_counter()
    out, kicks = refine.refine_within(insts, solution, max(budget - decode, 0.0) * count, route_len=route_len,
                                      threads=1, **knobs)
    return out, kicks, (time.perf_counter() - began) / count + decode


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sets", default="m5_n40,m8_n72,m12_n120")
    parser.add_argument("--budgets", default="0.05,0.5", help="core-seconds per map, decoding included")
    parser.add_argument("--variants", default="default", help="semicolon-separated")
    parser.add_argument("--start", default="greedy", help="the model's decoder (or heuristic:nearest)")
    parser.add_argument("--count", type=int, default=32)
    parser.add_argument("--objective", default="sum", choices=problem.OBJECTIVES)
    parser.add_argument("--reference", default=None, help="per-set .npz with cost (B,), {set} filled in")
    args = parser.parse_args()
    variants = args.variants.split(";")
    print(f"start {args.start}; {args.count} maps a set; one host thread")
    rows = []
    for name in args.sets.split(","):
        insts = load(name, args.count)
        insts = problem.with_objective(insts, args.objective)
        count = insts.half_sizes.shape[0]
        solved = pipeline.solve(args.start, insts, model=inference.shipped(insts.objective), threads=1,
                                compile_apart=True)
        decode = float(np.mean(solved.seconds))
        route_len = pipeline._route_length(insts)
        ref = None
        if args.reference:
            with np.load(args.reference.format(set=name)) as data:
                ref = float(np.mean(data["cost"][:count]))
        for budget in (float(b) for b in args.budgets.split(",")):
            for variant in variants:
                knobs = parse_variant(variant)
                refine.refine_within(insts, solved.solution, 0.0, route_len=route_len, threads=1, **knobs)
                out, kicks, spent = budgeted(insts, solved.solution, decode, budget, route_len, **knobs)
                total, span = jax.vmap(problem.evaluate)(insts, out)
                cost = float(np.mean(total if args.objective == "sum" else span))
                gap = "" if ref is None else f"{100 * (cost / ref - 1):7.2f}%"
                rows.append((name, budget, variant, cost, gap, spent, float(np.mean(kicks))))
                print(f"{name} @{budget:g} {variant:40s} cost {cost:9.4f} {gap} core-s {spent:.4f} "
                      f"kicks {np.mean(kicks):.1f}", flush=True)


if __name__ == "__main__":
    main()
