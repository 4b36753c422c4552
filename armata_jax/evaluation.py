"""Compare methods on the test sets or on any map file: the learned model,
heuristics and classical solvers.

Methods are :mod:`armata_jax.pipeline`'s strings (``armata solve --method``
takes the same): ``greedy``, ``augment:8+refine@0.05``, ``heuristic:nearest``,
``pyvrp:2``, ``exact``, ... Every method's solutions are validated and scored
by the same code (``io.validate_solutions``, ``problem.evaluate``), and its
time is counted in core-seconds per map, the same for every method (see
:mod:`armata_jax.pipeline`: a solver's maps each on one core; the model's
stages, on ``T`` host threads, their wall time ``x T / B``). The gap of a
method on an instance is ``100 * (cost / best - 1)``, ``best`` the cheapest
solution any method found for that instance; mean gaps are over the
instances that every method solved (the classical solvers may run on fewer,
``solver_count``).
"""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Iterator

import jax
import jax.numpy as jnp
import numpy as np

from armata_jax import checks, generator, io, pipeline, problem, strategies
from armata_jax.pipeline import Method, parse_method
from armata_jax.problem import Instance, Solution


def parse_sets(names: list[str]) -> list[str]:
    for name in names:
        if name not in generator.TEST_SETS:
            raise ValueError(f"unknown test set {name!r}; valid names: {', '.join(generator.TEST_SETS)}")
    return names


def _take(tree, count: int):
    return jax.tree_util.tree_map(lambda x: x[:count], tree)


def split_statistics(instance: Instance, solution: Solution) -> tuple[jax.Array, jax.Array]:
    """How a solution of one instance splits the areas among the agents:
    ``(share, excess)``, the fraction of the real areas given to the agent whose
    home is nearest to the area's centre, and the mean over the real
    areas of how much farther the area's centre is from its agent's home than
    from the nearest home."""
    n = instance.centers.shape[0]
    real = jnp.arange(n) < jnp.sum(instance.area_mask)  # decision rows that take an area
    area = jnp.where(real, solution.area, 0)
    dist = problem.distance(instance.centers[area][:, None], instance.homes[None])  # (N, M)
    dist = jnp.where(instance.agent_mask[None], dist, jnp.inf)
    own = jnp.take_along_axis(dist, jnp.clip(solution.agent, 0, dist.shape[1] - 1)[:, None], 1)[:, 0]
    nearest = jnp.min(dist, axis=1)
    count = jnp.maximum(jnp.sum(real), 1)
    share = jnp.sum(real & (own <= nearest)) / count
    excess = jnp.sum(jnp.where(real, own - nearest, 0.0)) / count
    return share, excess


def compare_models(models: list, sets: list[str], count: int, methods: list[str],
                   temperature: float = strategies.SAMPLE_TEMPERATURE) -> Iterator[dict]:
    """Saved models side by side on the first ``count`` maps of each test set,
    as defined (closed tours) and as open tours: yields a row per set, tours and
    method (a ``pipeline.solve`` model method, key 0), with ``costs`` (one
    (count,) float64 array per model) and ``near`` (per model, % of
    areas on the agent whose home is nearest, :func:`split_statistics`)."""
    for name in sets:
        base = generator.make_test_set(name, count)
        for closed in (True, False):
            maps = base.replace(return_to_start=jnp.full_like(base.return_to_start, closed))
            for method in methods:
                costs, near = [], []
                for model in models:
                    solved = pipeline.solve(method, maps, model=model, key=jax.random.PRNGKey(0),
                                            temperature=temperature)
                    share, _ = jax.vmap(split_statistics)(maps, solved.solution)
                    costs.append(np.asarray(solved.cost, np.float64))
                    near.append(100 * float(np.mean(share)))
                yield {"set": name, "tours": "closed" if closed else "open", "method": method,
                       "costs": costs, "near": near}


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
    objective: str | None = None,
    log=print,
) -> dict:
    """Run every method on every set and on the maps of every file in
    ``instances`` (``io.read_instances``: an ``.npz`` batch or one JSON map);
    write solutions, ``results.json``, ``results.md``, gap histograms and
    ``front.png`` (mean gap against core-seconds per map, ``plot.plot_front``) into
    ``out_dir``; return the results.

    ``count`` limits every source to its first instances (default: all, 1280
    per test set); ``solver_count`` the classical solvers further (they are
    slow). Gaps are computed on the instances every method solved. A file is
    named in the table by its stem; an output that would overwrite an input
    file is refused before any work. ``objective`` (None: each source's own)
    sets what every method minimises; gaps compare the objective's figure
    (the cost, or under ``"makespan"`` the makespan).
    """
    parsed = [parse_method(m) for m in methods]
    parse_sets(sets)
    if objective is not None:
        problem.check_objective(objective)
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

        model = inference.load_model(checkpoint, objective or "sum")
    out_dir.mkdir(parents=True, exist_ok=True)

    results: dict = {"count": count, "solver_count": solver_count, "checkpoint": checkpoint,
                     "objective": objective or "sum", "sets": {},
                     "sizes": {}, "files": {name: str(path) for name, path in zip(names[len(sets):], files)}}
    from tqdm.auto import tqdm

    # Each (source, method) is one step; a classical solver draws its maps' own bar below it.
    progress = tqdm(total=len(sources) * len(parsed), desc="evaluate", unit="run", disable=None, leave=False,
                    dynamic_ncols=True)
    for set_name, load in sources:
        instances = problem.with_objective(load(), objective)
        size = int(instances.half_sizes.shape[0])
        results["sizes"][set_name] = size
        costs: dict[str, np.ndarray] = {}
        rows: dict[str, dict] = {}
        for method in parsed:
            progress.set_postfix_str(f"{set_name} {method.name}")
            b = min(solver_count or size, size) if method.kind in ("solver", "exact") else size
            part = _take(instances, b)
            # Each stage compiled before it is timed: the times are the solving's alone.
            solved = pipeline.solve(method, part, model=model, key=jax.random.PRNGKey(seed), workers=workers,
                                    compile_apart=True)
            solution, seconds = solved.solution, solved.seconds
            io.validate_solutions(part, solution)
            cost, span = _evaluate_batch(part, solution)
            cost, span = np.asarray(cost, np.float64), np.asarray(span, np.float64)
            share, excess = (np.asarray(x, np.float64) for x in _split_batch(part, solution))
            io.save_solutions(out_dir / f"{set_name}__{method.file_stem}.npz", solution, cost, seconds,
                              instances=part, makespan=span)
            costs[method.name] = cost if instances.objective == "sum" else span
            rows[method.name] = {"instances": b, "mean_cost": float(cost.mean()),
                                 "mean_makespan": float(span.mean()), "mean_seconds": float(seconds.mean()),
                                 "nearest_home_pct": 100.0 * float(share.mean()),
                                 "home_excess": float(excess.mean())}
            log(f"{set_name} {method.name}: {b} instances, mean cost {cost.mean():.4f}, "
                f"mean makespan {span.mean():.4f}, {seconds.mean():.4g} core-s per map")
            progress.update(1)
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
        except ImportError as e:  # matplotlib missing
            log(f"no histogram: {e}")
    progress.close()
    try:
        from armata_jax import plot

        plot.plot_front(results["sets"], out_dir / "front.png")
    except ImportError as e:  # matplotlib missing
        log(f"no front figure: {e}")
    (out_dir / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    (out_dir / "results.md").write_text(markdown_table(results))
    return results


def _near(row: dict) -> str:
    # results.json files written before the statistic existed lack it.
    return f"{row['nearest_home_pct']:.1f}" if "nearest_home_pct" in row else ""


def markdown_table(results: dict) -> str:
    """The paper's layout: a row per method, per set mean cost, gap, makespan and
    core-seconds per map (``mean_seconds``); then the split: the % of areas on
    the agent whose home is nearest (``split_statistics``)."""
    sets = list(results["sets"])
    methods: list[str] = []
    for rows in results["sets"].values():
        methods += [m for m in rows if m not in methods]
    gap = "makespan gap %" if results.get("objective") == "makespan" else "gap %"
    head = "| method | " + " | ".join(f"{s} cost | {s} {gap} | {s} makespan | {s} core-s/map | {s} near %"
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
