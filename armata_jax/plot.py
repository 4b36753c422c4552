"""Pictures: a solved map and a run's learning curves (matplotlib, the ``eval`` extra)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from armata_jax import checks, problem
from armata_jax.problem import Instance, Solution


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover - matplotlib is in the eval extra
        raise checks.missing("matplotlib", "eval", "plotting") from e
    return plt


def _save(fig, path: str | os.PathLike) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        fig.savefig(tmp, format=path.suffix.lstrip(".") or "png", dpi=120, bbox_inches="tight")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _draw_plan(ax, instance: Instance, area, corner, pattern, steps: int, colours, fill: bool) -> None:
    """Draw the map and its first ``steps`` decisions on ``ax``: areas (filled in
    their agent's colour when ``fill``), sweeps, flights, the flight home once an
    agent's last area is assigned, starts as stars, and homes as squares where
    they differ from the starts."""
    from matplotlib.patches import Rectangle

    agents = np.asarray(instance.agents)
    homes = np.asarray(instance.homes)
    centers = np.asarray(instance.centers)
    half = np.asarray(instance.half_sizes)
    swath = float(instance.swath)
    m, n = agents.shape[0], centers.shape[0]
    exits = np.asarray(problem.mode_table(instance).exit)
    owner = np.full(n, -1)
    owner[area[:steps]] = np.asarray(problem.agent_of_step(np.arange(steps), m))
    for i in range(n):
        owned = fill and owner[i] >= 0
        ax.add_patch(Rectangle(tuple(centers[i] - half[i]), 2 * half[i], 2 * half[i], lw=0.6, ec="0.6",
                               fc=colours(owner[i] % colours.N) if owned else "none",
                               alpha=0.25 if owned else None))
    for a, decisions in enumerate(problem.agent_decisions(n, m)):
        col = colours(a % colours.N)
        pos = agents[a]
        done = [t for t in decisions if t < steps]
        for t in done:
            j, k, z = int(area[t]), int(corner[t]), int(pattern[t])
            sweep = problem.sweep_waypoints(centers[j], half[j], swath, k, z)
            ax.plot([pos[0], sweep[0, 0]], [pos[1], sweep[0, 1]], color=col, lw=1.2)
            ax.plot(sweep[:, 0], sweep[:, 1], color=col, lw=0.5)
            pos = exits[j, k, z]
        if bool(instance.return_to_start) and len(done) == len(decisions):  # an idle agent: at once
            ax.plot([pos[0], homes[a, 0]], [pos[1], homes[a, 1]], color=col, lw=1.2, ls="--")
        if not np.array_equal(homes[a], agents[a]):
            ax.plot(*homes[a], marker="s", ms=9, color=col, mec="k", mew=0.6, ls="none")
        ax.plot(*agents[a], marker="*", ms=14, color=col, mec="k", mew=0.6, ls="none")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    ax.set_aspect("equal")


def plot_solution(instance: Instance, solution: Solution, path: str | os.PathLike, title: str | None = None) -> None:
    """Draw one solved map: areas with their sweeps, each agent's path in its own
    colour, start positions as stars, homes apart from them as squares. ``instance``/``solution``: one, unpadded."""
    plt = _pyplot()
    m, n = instance.agents.shape[0], instance.centers.shape[0]
    area, corner, pattern = (np.asarray(x)[:n] for x in (solution.area, solution.corner, solution.pattern))
    cost, span = problem.evaluate(instance, solution)
    fig, ax = plt.subplots(figsize=(7, 7))
    _draw_plan(ax, instance, area, corner, pattern, n, plt.get_cmap("tab10" if m <= 10 else "tab20"), fill=False)
    ax.set_title(title or f"m={m}, n={n}: total cost {float(cost):.3f}, makespan {float(span):.3f}")
    _save(fig, path)
    plt.close(fig)


def plot_learning_curves(run_dir: str | os.PathLike, path: str | os.PathLike) -> None:
    """Training and validation cost, loss, entropy and gradient norm per epoch of a run."""
    plt = _pyplot()
    rows = _run_rows(run_dir)
    epoch = [r["epoch"] for r in rows]
    fig, axes = plt.subplots(2, 2, figsize=(10, 7))
    panels = [
        (axes[0, 0], [("train_cost", "train (sampled)"), ("baseline_cost", "baseline"),
                      ("val_greedy_cost", "validation (greedy)")], "total cost"),
        (axes[0, 1], [("loss", "loss")], "loss"),
        (axes[1, 0], [("entropy", "entropy")], "entropy per solution"),
        (axes[1, 1], [("grad_norm", "gradient norm")], "gradient norm (before clipping)"),
    ]
    for ax, series, label in panels:
        for key, name in series:
            if key in rows[0]:
                ax.plot(epoch, [r[key] for r in rows], label=name, marker=".")
        ax.set_xlabel("epoch")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if len(series) > 1:
            ax.legend()
    fig.suptitle(f"learning curves: {Path(run_dir).name}")
    _save(fig, path)
    plt.close(fig)


def _run_rows(run_dir: str | os.PathLike) -> list[dict]:
    metrics = Path(run_dir) / "metrics.jsonl"
    if not metrics.is_file():
        raise FileNotFoundError(f"no metrics.jsonl in {run_dir}")
    rows = [json.loads(line) for line in metrics.read_text().splitlines() if line.strip()]
    if not rows:
        raise ValueError(f"{metrics} holds no epochs yet")
    return rows


def plot_runs_against_time(
    runs: dict[str, str | os.PathLike], path: str | os.PathLike, start: float | None = None,
    title: str = "validation cost (greedy) against training time", until: float | None = None,
    top: float | None = None, offsets: dict[str, float] | None = None,
) -> None:
    """Validation greedy cost of several runs against their cumulative epoch
    time (``wall_s``, compilation included, plus an expert iteration's label
    rounds, ``label_s``), one line per run (``runs``: label
    -> run directory). ``start``: the starting model's validation cost, drawn
    at time 0 for every run (runs from one starting model); ``until``: draw
    only the epochs that end within that many minutes of the run's own time;
    ``top``: the highest cost on the axis; ``offsets``: label -> minutes spent
    before a run's first epoch that count to it (a label store's teacher
    time), added to its times after ``until`` is applied."""
    offsets = dict(offsets or {})
    unknown = sorted(set(offsets) - set(runs))
    if unknown:
        raise ValueError(f"offsets for runs not drawn: {', '.join(unknown)}")
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 5))
    for label, run_dir in runs.items():
        rows = _run_rows(run_dir)
        minutes = np.cumsum([r["wall_s"] + r.get("label_s", 0.0) for r in rows]) / 60.0
        cost = [r["val_greedy_cost"] for r in rows]
        if until is not None:
            keep = minutes <= until
            minutes, cost = minutes[keep], [c for c, k in zip(cost, keep) if k]
        if start is not None:
            minutes, cost = np.concatenate([[0.0], minutes]), [start] + cost
        shift = float(offsets.get(label, 0.0))
        if shift:
            label = f"{label} (+{shift:g} min before its first epoch)"
        ax.plot(minutes + shift, cost, label=label, marker=".", markersize=3)
    ax.set_xlabel("training time, minutes (epoch programs, compilation included)")
    ax.set_ylabel("validation cost, greedy")
    if top is not None:
        ax.set_ylim(top=top)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title(title)
    _save(fig, path)
    plt.close(fig)


def plot_gap_histograms(gaps: dict[str, np.ndarray], path: str | os.PathLike, title: str) -> None:
    """Histogram of each method's per-instance gap to the best (percent)."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 5))
    top = max((float(np.max(g)) for g in gaps.values() if len(g)), default=1.0)
    bins = np.linspace(0.0, max(top, 1e-3), 40)
    for name, g in gaps.items():
        ax.hist(g, bins=bins, alpha=0.5, label=name)
    ax.set_xlabel("gap to the best solution found (%)")
    ax.set_ylabel("instances")
    ax.set_title(title)
    ax.legend()
    _save(fig, path)
    plt.close(fig)


def plot_front(rows: dict[str, dict[str, dict]], path: str | os.PathLike) -> None:
    """Mean gap to the best solution found (%) against mean core-seconds per map
    (log scale), one panel per set, one point per method: ``rows[set][method]``
    holds ``mean_gap_pct`` and ``mean_seconds`` (``evaluation.evaluate``'s results)."""
    plt = _pyplot()
    sets = list(rows)
    fig, axes = plt.subplots(1, len(sets), figsize=(4.2 * len(sets), 4), squeeze=False)
    methods = list(dict.fromkeys(m for r in rows.values() for m in r))
    colours = plt.get_cmap("tab10" if len(methods) <= 10 else "tab20")
    for ax, name in zip(axes[0], sets):
        for i, method in enumerate(methods):
            r = rows[name].get(method)
            if r is not None:
                ax.plot(max(r["mean_seconds"], 1e-6), r["mean_gap_pct"], "o", color=colours(i % colours.N),
                        label=method)
        ax.set_xscale("log")
        ax.set_xlabel("core-seconds per map")
        ax.set_title(name)
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].set_ylabel("mean gap to the best found (%)")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    # Below the panels: however many methods, the legend never covers their titles.
    fig.legend(handles, labels, loc="upper center", ncol=min(5, len(methods)), bbox_to_anchor=(0.5, 0.0))
    _save(fig, path)
    plt.close(fig)


def plan_image(instance: Instance, solution: Solution, *, size: int = 512, title: str | None = None) -> np.ndarray:
    """One map and the decisions made so far as an RGB image, ``(size, size, 3)`` uint8.

    Drawn as :func:`plot_solution` draws a solved map (areas, sweeps, each
    agent's flights in its own colour, starts as stars, homes apart from them
    as squares), for a partial plan too:
    rows of ``solution`` with ``area`` -1 are decisions not yet made (as in
    ``env.solution`` of an unfinished state) and must come after the made
    ones; an agent's flight home is drawn once its last area is assigned.
    ``instance``/``solution``: one, unpadded. The default title gives the
    decisions made and their cost so far.
    """
    try:
        from matplotlib import colormaps
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure
    except ImportError as e:  # pragma: no cover - matplotlib is in the eval extra
        raise checks.missing("matplotlib", "eval", "plotting") from e
    if not isinstance(size, int) or isinstance(size, bool) or size < 64:
        raise ValueError(f"size must be an int >= 64 (pixels), got {size!r}")
    m, n = instance.agents.shape[0], instance.centers.shape[0]
    area, corner, pattern = (np.asarray(x)[:n].astype(np.int64) for x in
                             (solution.area, solution.corner, solution.pattern))
    made = area >= 0
    steps = int(made.sum())
    if not np.all(made[:steps]):
        raise ValueError("decisions not yet made (area -1) must come after the made ones")
    # A decision's cost depends only on the agent's decisions before it, so the
    # made prefix's costs are those of any completion of it.
    fill = lambda x: np.where(made, x, 0)
    per_decision = np.asarray(problem.decision_costs(instance, fill(area), fill(corner), fill(pattern)))
    cost = float(np.sum(np.where(made, per_decision, 0.0)) + np.sum(problem.idle_costs(instance)))
    inches = 6.4  # the figure's size in inches; dpi scales it to `size` pixels
    fig = Figure(figsize=(inches, inches), dpi=size / inches)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.07, 0.05, 0.9, 0.88))
    _draw_plan(ax, instance, area, corner, pattern, steps, colormaps["tab10" if m <= 10 else "tab20"], fill=True)
    ax.set_title(title or f"m={m}, n={n}: {steps}/{n} decisions, cost {cost:.3f}")
    canvas.draw()
    image = np.asarray(canvas.buffer_rgba())[..., :3].copy()
    return image
