"""Compare methods on the test sets or on any map file: the learned model,
heuristics and classical solvers.

Method names (``+refine`` or ``+refine:R`` may follow any of them: local search
and mode DP with ``R`` rounds, default 10, ``strategies.Refine``; ``+refine@S``
or ``+refine:R@S``: then iterated local search until the method has taken
about ``S`` seconds per instance):

- ``greedy``, ``sample:K``, ``augment:8``, ``augment:8+sample:K``, ``starts:K``: the learned
  model (:mod:`armata_jax.strategies`), its area orders with DP-optimal
  corners and patterns; ``greedy+raw`` etc.: with the network's own;
- ``heuristic:greedy``, ``heuristic:random``: the simple policies;
- ``ortools:SECONDS``, ``pyvrp:SECONDS``: classical solvers with a time limit
  per instance; ``exact``: the exact solver (small maps only).

Every method's solutions are validated and scored by the same code
(``io.validate_solutions``, ``problem.evaluate``). The gap of a method on an
instance is ``100 * (cost / best - 1)``, ``best`` the cheapest solution any
method found for that instance; mean gaps are over the instances that every
method solved (the classical solvers may run on fewer, ``solver_count``).
"""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from armata_jax import checks, generator, io, problem, strategies
from armata_jax.problem import Instance, Solution
from armata_jax.timing import timed

SOLVER = re.compile(r"^(ortools|pyvrp):([0-9]*\.?[0-9]+)$")


@dataclasses.dataclass(frozen=True)
class Method:
    """A parsed method name."""

    name: str
    kind: str  # "model", "heuristic", "solver", "exact"
    arg: str  # strategy (a decoder), policy name or solver name
    seconds: float = 0.0
    refine: strategies.Refine | None = None
    raw: bool = False  # a model's own corners and patterns, not the DP's

    @property
    def file_stem(self) -> str:
        return re.sub(r"[^A-Za-z0-9_.-]+", "_", self.name)


def parse_method(name: str) -> Method:
    """Parse a method name (module docstring); ``ValueError`` naming it otherwise."""
    base, refinement = strategies.split_refine(name)
    model_base, raw = strategies.split_raw(base)
    decoder = strategies.parse_decoder(model_base)
    if decoder is not None:
        try:
            strategies.Strategy(decoder, refinement, raw)
        except ValueError as e:
            raise ValueError(f"method {name!r}: {e}") from None
        return Method(name, "model", str(decoder), refine=refinement, raw=raw)
    if base in ("heuristic:greedy", "heuristic:random"):
        return Method(name, "heuristic", base.split(":")[1], refine=refinement)
    s = SOLVER.match(base)
    if s and float(s.group(2)) > 0:
        return Method(name, "solver", s.group(1), float(s.group(2)), refinement)
    if base == "exact":
        return Method(name, "exact", "exact", refine=refinement)
    raise ValueError(
        f"unknown method {name!r}; use {', '.join(strategies.forms())}, "
        "heuristic:greedy, heuristic:random, ortools:SECONDS, pyvrp:SECONDS or exact, "
        "optionally followed by +refine, +refine:ROUNDS, +refine@SECONDS or +refine:ROUNDS@SECONDS"
    )


def parse_sets(names: list[str]) -> list[str]:
    for name in names:
        if name not in generator.TEST_SETS:
            raise ValueError(f"unknown test set {name!r}; valid names: {', '.join(generator.TEST_SETS)}")
    return names


def _take(tree, count: int):
    return jax.tree_util.tree_map(lambda x: x[:count], tree)


def solve_with(method: Method, instances: Instance, model=None, workers: int = 1, seed: int = 0):
    """``(solution, seconds per instance (B,))`` of one method on a batch (after compilation)."""
    count = int(instances.half_sizes.shape[0])
    key = jax.random.PRNGKey(seed)
    if method.kind == "model":
        from armata_jax import inference

        variables, model_config = model
        measured = timed(inference.make_solver(model_config, method.arg), variables, instances, key, strategies.SAMPLE_TEMPERATURE)
        solution, seconds = measured.result[0], measured.per_instance(count)
        if method.refine is None and not method.raw:
            measured = timed(lambda sol: strategies.optimal_modes(instances, sol), solution)
            solution, seconds = measured.result, seconds + measured.per_instance(count)
    elif method.kind == "heuristic":
        from armata_jax import policies

        measured = timed(lambda: policies.solve_batch(instances, method.arg, key))
        solution, seconds = measured.result, measured.per_instance(count)
    else:
        from armata_jax.baselines import run

        solution, _, seconds = run.solve_instances(
            instances, method.arg if method.kind == "solver" else "exact",
            method.seconds or 1.0, workers,
        )
        seconds = np.asarray(seconds, np.float64)
    if method.refine is not None:
        measured = method.refine.timed(instances, solution, spent=float(np.sum(seconds)))
        solution, seconds = measured.result, seconds + measured.per_instance(count)
    return solution, seconds


def split_statistics(instance: Instance, solution: Solution) -> tuple[jax.Array, jax.Array]:
    """How a solution of one instance splits the areas among the agents:
    ``(share, excess)``, the fraction of the real areas given to the agent whose
    home (start) is nearest to the area's centre, and the mean over the real
    areas of how much farther the area's centre is from its agent's home than
    from the nearest home."""
    n = instance.centers.shape[0]
    real = jnp.arange(n) < jnp.sum(instance.area_mask)  # decision rows that take an area
    area = jnp.where(real, solution.area, 0)
    dist = problem.distance(instance.centers[area][:, None], instance.agents[None])  # (N, M)
    dist = jnp.where(instance.agent_mask[None], dist, jnp.inf)
    own = jnp.take_along_axis(dist, jnp.clip(solution.agent, 0, dist.shape[1] - 1)[:, None], 1)[:, 0]
    nearest = jnp.min(dist, axis=1)
    count = jnp.maximum(jnp.sum(real), 1)
    share = jnp.sum(real & (own <= nearest)) / count
    excess = jnp.sum(jnp.where(real, own - nearest, 0.0)) / count
    return share, excess


def _source_names(sets: list[str], files: list[str | Path]) -> list[str]:
    """The sets' names, then one name per file (its stem, made unique)."""
    names = list(sets)
    for path in files:
        stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(path).stem) or "maps"
        name, k = stem, 2
        while name in names:
            name, k = f"{stem}_{k}", k + 1
        names.append(name)
    return names


def _outputs(out_dir: Path, name: str, parsed: list[Method]) -> list[Path]:
    return [out_dir / f"{name}__{m.file_stem}.npz" for m in parsed] + [out_dir / f"gaps_{name}.png"]


_evaluate_batch = jax.jit(jax.vmap(problem.evaluate))
_split_batch = jax.jit(jax.vmap(split_statistics))


def evaluate(
    sets: list[str],
    methods: list[str],
    out_dir: str | Path,
    *,
    instances: list[str | Path] = (),
    count: int | None = None,
    solver_count: int | None = None,
    workers: int = 1,
    checkpoint: str | None = None,
    seed: int = 0,
    log=print,
) -> dict:
    """Run every method on every set and on the maps of every file in
    ``instances`` (``io.read_instances``: an ``.npz`` batch or one JSON map);
    write solutions, ``results.json``, ``results.md``, gap histograms and
    ``front.png`` (mean gap against seconds per map, ``plot.plot_front``) into
    ``out_dir``; return the results.

    ``count`` limits every source to its first instances (default: all, 1280
    per test set); ``solver_count`` the classical solvers further (they are
    slow). Gaps are computed on the instances every method solved. A file is
    named in the table by its stem; an output that would overwrite an input
    file is refused before any work.
    """
    parsed = [parse_method(m) for m in methods]
    parse_sets(sets)
    files = [Path(f) for f in instances]
    if not sets and not files:
        raise ValueError("nothing to evaluate: give test sets or instance files")
    set_size = min([generator.TEST_SETS[name].count for name in sets], default=None)
    if count is not None and not 1 <= count <= (set_size or count):
        raise ValueError(f"count must be in 1..{set_size or 'the file sizes'}, got {count}")
    if solver_count is not None and not 1 <= solver_count <= (count or solver_count):
        raise ValueError(f"solver count must be in 1..{count or 'count'}, got {solver_count}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    out_dir = Path(out_dir)
    names = _source_names(sets, files)
    written = [out_dir / "results.json", out_dir / "results.md", out_dir / "front.png"]
    written += [p for name in names for p in _outputs(out_dir, name, parsed)]
    for path in files:
        for out in written:
            if checks.same_file(path, out):
                raise ValueError(f"the output {out} would overwrite the input {path}; choose another --out")
    sources = [(name, lambda name=name: generator.make_test_set(name, count)) for name in sets]
    for name, path in zip(names[len(sets):], files):
        loaded = io.read_instances(path)[0]  # read (and validate) every file before any work
        sources.append((name, lambda x=loaded: x if count is None else _take(x, count)))
    model = None
    if any(p.kind == "model" for p in parsed):
        from armata_jax import inference

        model = inference.load_model(checkpoint or inference.SHIPPED_MODEL)
    out_dir.mkdir(parents=True, exist_ok=True)

    results: dict = {"count": count, "solver_count": solver_count, "checkpoint": checkpoint, "sets": {},
                     "sizes": {}, "files": {name: str(path) for name, path in zip(names[len(sets):], files)}}
    for set_name, load in sources:
        instances = load()
        size = int(instances.half_sizes.shape[0])
        results["sizes"][set_name] = size
        costs: dict[str, np.ndarray] = {}
        rows: dict[str, dict] = {}
        for method in parsed:
            b = min(solver_count or size, size) if method.kind in ("solver", "exact") else size
            part = _take(instances, b)
            solution, seconds = solve_with(method, part, model, workers, seed)
            io.validate_solutions(part, solution)
            cost, span = _evaluate_batch(part, solution)
            cost, span = np.asarray(cost, np.float64), np.asarray(span, np.float64)
            share, excess = (np.asarray(x, np.float64) for x in _split_batch(part, solution))
            io.save_solutions(out_dir / f"{set_name}__{method.file_stem}.npz", solution, cost, seconds,
                              instances=part)
            costs[method.name] = cost
            rows[method.name] = {"instances": b, "mean_cost": float(cost.mean()),
                                 "mean_makespan": float(span.mean()), "mean_seconds": float(seconds.mean()),
                                 "nearest_home_pct": 100.0 * float(share.mean()),
                                 "home_excess": float(excess.mean())}
            log(f"{set_name} {method.name}: {b} instances, mean cost {cost.mean():.4f}, "
                f"{seconds.mean():.4g} s per instance")
        # Gaps on the instances every method solved, so that they are comparable.
        common = min(c.size for c in costs.values())
        best = np.min(np.stack([c[:common] for c in costs.values()]), axis=0)
        gaps = {}
        for name, c in costs.items():
            gaps[name] = 100.0 * (c[:common] / best - 1.0)
            rows[name]["mean_gap_pct"] = float(gaps[name].mean())
            rows[name]["gap_instances"] = common
        results["sets"][set_name] = rows
        try:
            from armata_jax import plot

            plot.plot_gap_histograms(gaps, out_dir / f"gaps_{set_name}.png",
                                     f"{set_name}: gap to the best solution found")
        except RuntimeError as e:  # matplotlib missing
            log(f"no histogram: {e}")
    try:
        from armata_jax import plot

        plot.plot_front(results["sets"], out_dir / "front.png")
    except RuntimeError as e:  # matplotlib missing
        log(f"no front figure: {e}")
    (out_dir / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    (out_dir / "results.md").write_text(markdown_table(results))
    return results


def _near(row: dict) -> str:
    # results.json files written before the statistic existed lack it.
    return f"{row['nearest_home_pct']:.1f}" if "nearest_home_pct" in row else ""


def markdown_table(results: dict) -> str:
    """The paper's layout: a row per method, per set mean cost, gap, makespan and
    seconds; then the split: the % of areas on the agent whose home is nearest
    (``split_statistics``)."""
    sets = list(results["sets"])
    methods: list[str] = []
    for rows in results["sets"].values():
        methods += [m for m in rows if m not in methods]
    head = "| method | " + " | ".join(f"{s} cost | {s} gap % | {s} makespan | {s} s/inst | {s} near %"
                                  for s in sets) + " |"
    sep = "|---|" + "---:|" * (5 * len(sets))
    lines = [head, sep]
    for m in methods:
        cells = []
        for s in sets:
            r = results["sets"][s].get(m)
            if r is None:
                cells += ["", "", "", "", ""]
            else:
                size = results.get("sizes", {}).get(s, results["count"])  # older files lack sizes
                n = "" if r["instances"] == size else f" ({r['instances']})"
                cells += [f"{r['mean_cost']:.3f}{n}", f"{r['mean_gap_pct']:.2f}", f"{r['mean_makespan']:.3f}",
                          f"{r['mean_seconds']:.3g}", _near(r)]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
