"""Mode refinement and local search on greedy solutions.

    python benchmarks/bench_refine.py [--count 128] [--sizes 8x72,12x180] [--chunk C] [--segments 0,8]
                                      [--threads 1,2]

For ``count`` random instances of each ``(m, n)`` (``generate_batch`` with
``PRNGKey(0)``), prints the mean total cost of the greedy solutions, after
``refine_modes`` and after ``refine`` with ``rounds=1``, ``10`` and ``50``
for each ``segments`` (partners of the segment exchanges, 0: none), and the
time per instance of each, measured on a second call (after compilation;
``rounds`` is traced, so the round counts share one compiled program).
``rounds=1`` is about the time of one search round (plus the layout changes
and ``refine_modes``, about the ``refine_modes`` line). ``--threads`` times
each of those host-thread counts (default: ``refine``'s, the CPU's cores).
"""

from __future__ import annotations

import argparse
import functools
import itertools
import sys
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import timed  # noqa: E402

from armata_jax import generator, policies, problem, refine  # noqa: E402


def mean_cost(instances, solution) -> float:
    return float(jax.vmap(problem.evaluate)(instances, solution)[0].mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=128)
    parser.add_argument("--sizes", default="8x72,12x180", help="comma-separated MxN")
    parser.add_argument("--chunk", type=int, default=None, help="instances searched at once (refine's default)")
    parser.add_argument("--segments", default="0,8", help="comma-separated segment-exchange partners to time")
    parser.add_argument("--threads", default=None, help="comma-separated host-thread counts (default: refine's)")
    args = parser.parse_args()
    print(f"jax {jax.__version__} on {jax.devices()[0].platform}, {args.count} instances per size")
    for size in args.sizes.split(","):
        m, n = (int(v) for v in size.split("x"))
        insts = generator.generate_batch(jax.random.PRNGKey(0), m, n, args.count)
        greedy = policies.solve_batch(insts, "nearest", jax.random.PRNGKey(0))
        print(f"({m},{n}) greedy              cost {mean_cost(insts, greedy):9.4f}")

        run = timed(refine.refine_modes, insts, greedy)
        print(f"({m},{n}) refine_modes        cost {mean_cost(insts, run.result):9.4f}  "
              f"{run.seconds / args.count * 1e3:8.2f} ms/instance  (first call {run.compile_seconds:.1f} s)")

        threads = [None] if args.threads is None else [int(v) for v in args.threads.split(",")]
        for segments, thread in itertools.product((int(v) for v in args.segments.split(",")), threads):
            search = functools.partial(refine.refine, chunk=args.chunk, segments=segments, threads=thread)
            label = "" if thread is None else f" threads={thread}"
            for rounds in (1, 10, 50):
                run = timed(search, insts, greedy, rounds)
                print(f"({m},{n}) refine segments={segments:<2d}{label} rounds={rounds:<3d}   cost "
                      f"{mean_cost(insts, run.result):9.4f}  {run.seconds / args.count * 1e3:8.2f} ms/instance  "
                      f"(first call {run.compile_seconds:.1f} s)")


if __name__ == "__main__":
    main()
