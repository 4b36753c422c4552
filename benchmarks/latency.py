"""What a caller waits for a plan: a fresh ``armata solve``, ``armata serve``, and PyVRP.

    python benchmarks/latency.py [--sizes 5x40,8x72,12x120] [--methods greedy,augment:8+refine@0.05]
                                 [--requests 200] [--json FILE]

Prints one markdown table, all of it measured in this one run (keep the
machine quiet):

- a fresh-process ``armata solve one.json --out plan.json`` on one (8, 72)
  map, cold (an empty compilation cache) and warm (its second call), wall
  seconds from the parent, three times each;
- the service (``armata serve --warm`` every size), wall milliseconds per
  request from the client (p50, p95, p99) and requests per second, with 1 and
  with 8 concurrent clients on keep-alive connections, per size and method;
  held-out maps (seed 2026), 8 of them in turn;
- PyVRP's Python API on the same maps at 0.1 s: from a fresh process (import,
  model built, solved; three times) and inside a warm process.

The clients run in this process, so on a 2-core machine they share the
cores with the server: the figures are what one machine does end to end.
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import pickle
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SEED = 2026
MAPS_PER_SIZE = 8
CLI_SIZE = (8, 72)
PYVRP_SECONDS = 0.1
REPEATS = 3


def _maps(m: int, n: int) -> list[dict]:
    import jax

    import armata_jax as aj
    from armata_jax import io

    batch = aj.generate(num_agents=m, num_areas=n, count=MAPS_PER_SIZE, seed=SEED)
    return [io.instance_json(jax.tree_util.tree_map(lambda x: x[b], batch)) for b in range(MAPS_PER_SIZE)]


def _percentiles(seconds: list[float]) -> dict[str, float]:
    ms = np.asarray(seconds) * 1e3
    return {f"p{q}": float(np.percentile(ms, q)) for q in (50, 95, 99)}


def cli_calls(workdir: Path) -> dict[str, list[float]]:
    """Wall seconds of fresh ``armata solve`` calls: cold and warm, ``REPEATS`` each."""
    one = workdir / "one.json"
    one.write_text(json.dumps(_maps(*CLI_SIZE)[0]))
    out = {"cold": [], "warm": []}
    for r in range(REPEATS):
        env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
        env["ARMATA_CACHE_DIR"] = str(workdir / f"cache{r}")
        for kind in ("cold", "warm"):
            began = time.perf_counter()
            subprocess.run([sys.executable, "-m", "armata_jax", "solve", str(one), "--out", str(workdir / "plan.json")],
                           check=True, env=env, capture_output=True)
            out[kind].append(time.perf_counter() - began)
    return out


class Served:
    def __init__(self, sizes: str, cache: Path):
        env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
        env["ARMATA_CACHE_DIR"] = str(cache)
        self.proc = subprocess.Popen([sys.executable, "-m", "armata_jax", "serve", "--port", "0", "--warm", sizes],
                                     stdout=subprocess.PIPE, text=True, env=env)
        line = self.proc.stdout.readline()
        self.port = int(line.split("http://127.0.0.1:")[1].split()[0])
        began = time.perf_counter()
        while True:
            try:
                if self._call("GET", "/health")[0] == 200:
                    break
            except ConnectionError:
                pass
            time.sleep(0.2)
        self.warm_seconds = time.perf_counter() - began

    def _call(self, verb, path, body=None, conn=None):
        own = conn is None
        conn = conn or http.client.HTTPConnection("127.0.0.1", self.port, timeout=300)
        conn.request(verb, path, body, {"Content-Type": "application/json"})
        response = conn.getresponse()
        data = response.read()
        if own:
            conn.close()
        return response.status, data

    def load(self, bodies: list[bytes], clients: int, requests: int) -> dict:
        """``requests`` in all from ``clients`` threads, each on one keep-alive connection."""
        lat: list[float] = []
        errors = [0]
        lock = threading.Lock()

        def client(c, count):
            conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=300)
            mine = []
            for k in range(count // clients):
                body = bodies[(c + k * clients) % len(bodies)]
                began = time.perf_counter()
                status, _ = self._call("POST", "/solve", body, conn)
                mine.append(time.perf_counter() - began)
                if status != 200:
                    with lock:
                        errors[0] += 1
            conn.close()
            with lock:
                lat.extend(mine)

        def burst(count):
            threads = [threading.Thread(target=client, args=(c, count)) for c in range(clients)]
            began = time.perf_counter()
            for t in threads:
                t.start()
            for t in threads:
                t.join()
            return time.perf_counter() - began

        # The batch sizes this many clients meet compiled before the clock runs.
        burst(4 * clients)
        lat.clear()
        errors[0] = 0
        wall = burst(requests)
        return {**_percentiles(lat), "per_second": len(lat) / wall, "errors": errors[0], "requests": len(lat)}

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=120)


_FRESH_PYVRP = """
import pickle, sys, time
began = time.perf_counter()
from armata_jax.baselines import pyvrp_solver
graph = pickle.load(open(sys.argv[1], "rb"))
pyvrp_solver.solve_graph(graph, float(sys.argv[2]))
"""


def pyvrp_calls(sizes: list[tuple[int, int]], workdir: Path) -> dict:
    """PyVRP at ``PYVRP_SECONDS`` on each size's maps: fresh processes and a warm one."""
    import armata_jax as aj
    from armata_jax.baselines import modes, pyvrp_solver

    out = {}
    for m, n in sizes:
        batch = aj.generate(num_agents=m, num_areas=n, count=MAPS_PER_SIZE, seed=SEED)
        graphs = modes.build_mode_graphs(batch)
        path = workdir / f"graph_{m}x{n}.pkl"
        path.write_bytes(pickle.dumps(graphs[0]))
        fresh = []
        for _ in range(REPEATS):
            began = time.perf_counter()
            subprocess.run([sys.executable, "-c", _FRESH_PYVRP, str(path), str(PYVRP_SECONDS)], check=True)
            fresh.append(time.perf_counter() - began)
        warm = []
        for g in graphs:
            began = time.perf_counter()
            pyvrp_solver.solve_graph(g, PYVRP_SECONDS)
            warm.append(time.perf_counter() - began)
        out[f"{m}x{n}"] = {"fresh_s": fresh, "warm": _percentiles(warm)}
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="5x40,8x72,12x120")
    parser.add_argument("--methods", default="greedy,augment:8+refine@0.05")
    parser.add_argument("--requests", type=int, default=200, help="requests per (size, method, clients)")
    parser.add_argument("--json", default=None, help="also write the figures here")
    args = parser.parse_args(argv)
    from armata_jax import service

    sizes = service.parse_sizes(args.sizes)
    methods = args.methods.split(",")
    results: dict = {"machine": f"{os.cpu_count()} cores", "started": time.strftime("%Y-%m-%d %H:%M")}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        results["cli"] = cli_calls(work)
        served = Served(args.sizes, work / "serve-cache")
        results["serve_warm_s"] = served.warm_seconds
        results["serve"] = {}
        try:
            for m, n in sizes:
                bodies = [json.dumps(one).encode() for one in _maps(m, n)]
                for method in methods:
                    with_method = [json.dumps({**json.loads(b), "method": method}).encode() for b in bodies]
                    for clients in (1, 8):
                        requests = args.requests if "refine@" not in method else max(16, args.requests // 4)
                        results["serve"][f"{m}x{n} {method} {clients}"] = served.load(with_method, clients, requests)
        finally:
            served.stop()
        results["pyvrp"] = pyvrp_calls(sizes, work)

    cli = results["cli"]
    print(f"## Latency ({results['machine']}, {results['started']})\n")
    print(f"Fresh-process `armata solve one.json` ({CLI_SIZE[0]}, {CLI_SIZE[1]}): cold "
          f"{', '.join(f'{s:.2f}' for s in cli['cold'])} s; warm (second call) "
          f"{', '.join(f'{s:.2f}' for s in cli['warm'])} s. `armata serve --warm {args.sizes}`: healthy after "
          f"{results['serve_warm_s']:.1f} s.\n")
    print("| map | method | clients | p50 ms | p95 ms | p99 ms | requests/s | errors |")
    print("|---|---|---|---|---|---|---|---|")
    for key, r in results["serve"].items():
        size, method, clients = key.split(" ")
        print(f"| {size} | `{method}` | {clients} | {r['p50']:.1f} | {r['p95']:.1f} | {r['p99']:.1f} | "
              f"{r['per_second']:.0f} | {r['errors']} |")
    for size, r in results["pyvrp"].items():
        fresh = ", ".join(f"{s:.2f}" for s in r["fresh_s"])
        print(f"| {size} | PyVRP {PYVRP_SECONDS:g} s, fresh process | 1 | {fresh} s (each) | | | | |")
        print(f"| {size} | PyVRP {PYVRP_SECONDS:g} s, warm process | 1 | {r['warm']['p50']:.1f} | "
              f"{r['warm']['p95']:.1f} | {r['warm']['p99']:.1f} | {1e3 / r['warm']['p50']:.1f} | |")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
