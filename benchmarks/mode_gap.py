"""How good are a model's corner/pattern choices? Re-choose them optimally.

    python benchmarks/mode_gap.py [--checkpoint DIR] [--count 256] [--sets m4_n24,...]

For each test set: mean cost of the model's greedy solutions and of the greedy
heuristic's, each as decoded and after ``refine.refine_modes`` (the DP that keeps
every agent's areas and their order and picks the best corners and patterns).
A large drop under the DP means the policy orders areas well but picks modes
badly.
"""

from __future__ import annotations

import argparse

import jax

from armata_jax import generator, inference, pipeline, policies, problem, refine


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=str(inference.SHIPPED_MODEL))
    parser.add_argument("--count", type=int, default=256)
    parser.add_argument("--sets", default=",".join(generator.TEST_SETS))
    args = parser.parse_args()
    variables, config = inference.load_model(args.checkpoint)
    cost = lambda inst, sol: float(jax.vmap(problem.evaluate)(inst, sol)[0].mean())
    print(f"# {args.checkpoint}, first {args.count} instances per set")
    print("| set | model | model, DP modes | change | heuristic | heuristic, DP modes | change |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for name in args.sets.split(","):
        inst = generator.make_test_set(name, args.count)
        route_len = refine.max_route_length(inst)
        row = [name]
        for sol in (pipeline.solve("greedy+raw", inst, model=(variables, config)).solution,
                    policies.solve_batch(inst, "greedy", jax.random.PRNGKey(0))):
            before = cost(inst, sol)
            after = cost(inst, refine.refine_modes(inst, sol, route_len=route_len))
            row += [f"{before:.3f}", f"{after:.3f}", f"{100 * (after / before - 1):+.1f}%"]
        print("| " + " | ".join(row) + " |", flush=True)


if __name__ == "__main__":
    main()
