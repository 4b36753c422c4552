"""Where a one-map ``armata solve`` call's seconds go, cold and warm.

    python benchmarks/startup.py [--size 8x72] [--method greedy] [--repeats 3]

Runs the steps of ``armata solve one.json --out plan.json`` in fresh
processes, each step timed: Python and the imports, the cache set-up, the
model's load (orbax), reading the map, the solve (tracing and compiling, or
loading from the compilation cache, apart from the run itself), scoring and
writing. "cold" starts from an empty compilation cache, "warm" is the next
call with the cache it left. Prints the median of ``--repeats`` of each.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

STEPS = """
import json, sys, time
began = float(sys.argv[1])
marks = {"python": time.time() - began}
t = time.perf_counter()
import jax
from armata_jax import cli, io
marks["imports"] = time.perf_counter() - t; t = time.perf_counter()
from armata_jax import compile_cache
compile_cache.enable()
from armata_jax import inference
marks["cache and orbax imports"] = time.perf_counter() - t; t = time.perf_counter()
model = inference.load_model()
marks["load the model"] = time.perf_counter() - t; t = time.perf_counter()
instances, _ = io.read_instances(sys.argv[2])
marks["read the map"] = time.perf_counter() - t; t = time.perf_counter()
from armata_jax import pipeline
solved = pipeline.solve(sys.argv[4], instances, model=model, key=jax.random.PRNGKey(0), compile_apart=True)
total = time.perf_counter() - t
marks["trace and compile (or load)"] = solved.compile_seconds
marks["solve"] = solved.wall
marks["solve: the rest"] = total - solved.compile_seconds - solved.wall
t = time.perf_counter()
cost, span = cli._evaluate(instances, solved.solution)
first = jax.tree_util.tree_map(lambda x: x[0], solved.solution)
io.save_solution_json(sys.argv[3], first, float(cost[0]), float(span[0]), num_agents=int(instances.agents.shape[-2]))
marks["score and write"] = time.perf_counter() - t
print(json.dumps(marks))
"""


def run_once(map_path: Path, out: Path, method: str, env: dict) -> dict[str, float]:
    began = time.time()
    result = subprocess.run([sys.executable, "-c", STEPS, repr(began), str(map_path), str(out), method],
                            env=env, capture_output=True, text=True, check=True)
    marks = json.loads(result.stdout.strip().splitlines()[-1])
    marks["wall"] = time.time() - began
    return marks


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="8x72")
    parser.add_argument("--method", default="greedy")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)
    import jax

    import armata_jax as aj
    from armata_jax import io, service

    (m, n), = service.parse_sizes(args.size)
    one = jax.tree_util.tree_map(lambda x: x[0], aj.generate(num_agents=m, num_areas=n, seed=2026))
    runs: dict[str, list[dict]] = {"cold": [], "warm": []}
    with tempfile.TemporaryDirectory() as tmp:
        map_path = Path(tmp) / "one.json"
        io.save_instance(map_path, one)
        for r in range(args.repeats):
            env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
            env["ARMATA_CACHE_DIR"] = str(Path(tmp) / f"cache{r}")
            for kind in ("cold", "warm"):
                runs[kind].append(run_once(map_path, Path(tmp) / "plan.json", args.method, env))
    steps = list(runs["cold"][0])
    print(f"One ({m}, {n}) map, `{args.method}`, fresh processes, median of {args.repeats} ({os.cpu_count()} cores)\n")
    print("| step | cold s | warm s |")
    print("|---|---|---|")
    for step in steps:
        cold, warm = (float(np.median([r[step] for r in runs[k]])) for k in ("cold", "warm"))
        print(f"| {step} | {cold:.3f} | {warm:.3f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
