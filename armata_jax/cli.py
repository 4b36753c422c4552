"""The ``armata`` command (also ``python -m armata_jax``).

Subcommands (each also takes ``--help``)::

    armata generate --m M --n N --count B --seed S --out FILE.npz [--swath W] [--open] [--clusters K]
    armata testsets --out DIR [--only NAME ...]
    armata score MAPS PLANS [--json]
    armata solve MAPS --out PLANS [--method METHOD] [--checkpoint DIR] [--raw-modes] [--seed S]
                 [--workers W] [--objective sum|makespan] [--plot FILE.png] [--plot-index I]
    armata replan MAP PLAN --at T [--add NEW.json] --out NEWPLAN [--map-out NEWMAP]
                 [--method METHOD] [--checkpoint DIR] [--raw-modes] [--seed S] [--workers W]
    armata serve [--host H] [--port P] [--warm MxN[,MxN...]] [--method METHOD] [--checkpoint DIR]
                 [--timeout S] [--max-areas N] [--max-agents M]
    armata warm --sizes MxN[,MxN...] [--method METHOD] [--checkpoint DIR]
    armata plot-run RUN_DIR --out FILE.png
    armata compare-runs LABEL=RUN_DIR [LABEL=RUN_DIR ...] --out FILE.png
                 [--start COST] [--until MINUTES] [--top COST] [--offset LABEL=MINUTES ...]

``solve --method`` takes the method strings of :mod:`armata_jax.pipeline`,
the same as ``evaluate.py --methods``: the model's ``greedy`` (default),
``sample:K``, ``augment:8``, ``augment:8+sample:K``, ``starts:K`` (``+raw``:
the network's own corners and patterns, as ``--raw-modes``),
``heuristic:nearest``, ``heuristic:random``, ``ortools:S``, ``pyvrp:S``,
``exact``, each optionally followed by ``+refine[:R][@S]``: local search of
at most R rounds (default 10), then with ``@S`` iterated local search until
the solve has spent S core-seconds per map. ``--checkpoint`` applies to the
model's methods, ``--workers`` (processes, default 1) to the classical
solvers. Times (the printed ones, the plans' ``seconds``) are core-seconds
per map, compilation apart (:mod:`armata_jax.pipeline`).

``solve`` refuses the flags that ``--method`` replaced (``--policy``,
``--strategy``, ``--seconds``, ``--refine``, ``--rounds``, ``--time-limit``)
with one line naming the ``--method`` to give instead (:data:`REMOVED`).

``replan`` re-makes one map's plan at the moment ``T`` (PROBLEM.md's
Replanning, :mod:`armata_jax.replan`): the areas not begun and those of
``--add`` (``io.load_areas``' JSON) are planned from where the agents are
free with ``--method`` (the options of ``solve``); it prints the executed
cost, the new plan's cost and the mission's cost, and writes the new plan
(and with ``--map-out`` the new map it solves).

``MAPS`` is a batch of maps as ``.npz`` or one map as JSON, ``PLANS`` the
solutions as ``.npz`` or one map's JSON routes (PROBLEM.md's formats, told
apart by content, else by suffix: :func:`armata_jax.io.file_format`).
``solve --objective`` sets what is minimised (PROBLEM.md's Objective),
overriding the maps' file; the model's methods then use the shipped model of
that objective (``inference.shipped_model``).
``solve --out`` writes JSON routes when it ends in ``.json`` (one map only),
else ``.npz``. No command writes over a file it reads: an output that is an
input (by any path) is refused before any work.

Every command that compiles keeps the programs in the persistent
compilation cache of :mod:`armata_jax.compile_cache` (``ARMATA_CACHE_DIR``
moves it, ``ARMATA_CACHE_DIR=off`` turns it off), so that a second call
loads what the first compiled.

User errors (missing files, invalid input, bad arguments) print one line
starting with ``armata: error:`` on stderr and return a non-zero status: 2 for
bad arguments and invalid input, 1 for other failures (I/O, generation, a
missing extra, named with its ``pip install``).
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import sys
from typing import Callable, Sequence

import numpy as np

from armata_jax import checks

PROG = "armata"
EXIT_FAILURE = 1
EXIT_INVALID = 2
# Relative disagreement between a file's stored cost and the recomputed one
# beyond which `score` warns.
COST_RTOL = 1e-4


class CLIError(Exception):
    """A user error: printed as ``armata: error: <message>``, exit ``code``."""

    def __init__(self, message: str, code: int = EXIT_FAILURE):
        super().__init__(message)
        self.code = code


# ------------------------------------------------------------------------ methods

DEFAULT_METHOD = "greedy"
# The solve flags that --method replaced, each with what to give instead; the
# parser refuses them by name so that a script using one learns its --method.
REMOVED = {
    "--policy": "--method heuristic:nearest, heuristic:random, ortools:S, pyvrp:S (S seconds per map) or exact",
    "--strategy": "--method with the same string, e.g. --method augment:8",
    "--seconds": "--method ortools:S or pyvrp:S (S seconds per map)",
    "--refine": "--method METHOD+refine@0.05, e.g. greedy+refine@0.05",
    "--rounds": "--method METHOD+refine:R (R refinement rounds), e.g. greedy+refine:10",
    "--time-limit": "--method METHOD+refine@S (S core-seconds per map), e.g. greedy+refine@0.1",
}
# --policy's values and their methods, for a sharper message than REMOVED's.
REMOVED_POLICIES = {
    "model": "--method greedy (or another of the model's methods)",
    "nearest": "--method heuristic:nearest",
    "greedy": "--method heuristic:nearest",
    "random": "--method heuristic:random",
    "ortools": "--method ortools:S (S seconds per map)",
    "pyvrp": "--method pyvrp:S (S seconds per map)",
    "exact": "--method exact",
}


# --------------------------------------------------------------------- arguments


def _int_at_least(minimum: int, what: str) -> Callable[[str], int]:
    """An argparse type: an integer >= ``minimum``, described as ``what``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
        return value

    return parse


_positive_int = _int_at_least(1, "a positive integer")
_nonnegative_int = _int_at_least(0, "a non-negative integer")


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (value > 0 and np.isfinite(value)):
        raise argparse.ArgumentTypeError(f"expected a positive finite number, got {text}")
    return value


class _Removed(argparse.Action):
    """A removed flag: refused at once with ``CLIError`` naming what to use."""

    def __call__(self, parser, namespace, values, option_string=None):
        flag = self.option_strings[0]
        use = REMOVED_POLICIES.get(values, REMOVED[flag]) if flag == "--policy" else REMOVED[flag]
        raise CLIError(f"{flag} was removed; use {use}; see --method in '{parser.prog} --help'", EXIT_INVALID)


class _Parser(argparse.ArgumentParser):
    """Raises instead of exiting, so ``main`` returns the status."""

    def error(self, message):
        raise CLIError(f"{message} (see '{self.prog} --help')", EXIT_INVALID)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog=PROG,
        description="ARMATA multi-agent area-coverage routing: instances, solving and scoring "
        "(file formats: see armata_jax.io and PROBLEM.md).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    p = sub.add_parser("generate", help="write a batch of random instances (.npz)",
                       description="Write COUNT random instances with M agents and N areas.")
    p.add_argument("--m", type=_positive_int, required=True, help="number of agents")
    p.add_argument("--n", type=_positive_int, required=True, help="number of areas")
    p.add_argument("--count", type=_positive_int, required=True, help="number of instances B")
    p.add_argument("--seed", type=_nonnegative_int, required=True, help="PRNG seed (jax.random.PRNGKey(seed))")
    p.add_argument("--out", required=True, metavar="FILE.npz", help="output instances file")
    p.add_argument("--swath", type=_positive_float, default=0.01, help="sensor swath width (default 0.01)")
    p.add_argument("--open", action="store_true", help="agents do not return to their start (return_to_start false)")
    p.add_argument("--clusters", type=_nonnegative_int, default=0, metavar="K",
                   help="crowd the areas about K random centres (default 0: the paper's uniform maps)")
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("testsets", help="write the fixed test sets",
                       description="Write the five fixed test sets to DIR/test_<name>.npz.")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory (created if missing)")
    p.add_argument("--only", action="append", metavar="NAME", help="write only this set (repeatable), e.g. m5_n40")
    p.set_defaults(func=cmd_testsets)

    p = sub.add_parser("score", help="validate and score solutions",
                       description="Validate every solution against its instance and print each "
                       "instance's total cost and makespan, then the means.")
    p.add_argument("instances", metavar="MAPS", help="maps: an .npz batch or one map as JSON")
    p.add_argument("solutions", metavar="PLANS", help="their solutions: .npz, or JSON routes for one map")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=cmd_score)

    p = sub.add_parser("solve", help="solve maps with the model, a heuristic or a classical solver",
                       description="Solve every instance and save the solutions with their costs "
                       "and core-seconds per map (compilation is timed and reported separately). By default "
                       "the shipped trained model decodes greedily.")
    p.add_argument("instances", metavar="MAPS", help="maps: an .npz batch or one map as JSON")
    p.add_argument("--out", required=True, metavar="PLANS",
                   help="output: JSON routes if it ends in .json (one map only), else .npz solutions")
    from armata_jax import pipeline  # the method grammar's words

    p.add_argument("--method", default=None, metavar="METHOD",
                   help=f"default {DEFAULT_METHOD}; {pipeline.method_help()}. The same strings as "
                   "evaluate.py --methods (armata_jax.pipeline)")
    p.add_argument("--checkpoint", default=None, metavar="DIR",
                   help="model directory for the model's methods (a run's best_model/; default: the shipped model)")
    p.add_argument("--raw-modes", action="store_true",
                   help="keep the network's own corners and patterns (the paper's numbers; the same as a "
                   "model method ending in +raw); by default the model's area orders get optimal ones by DP")
    p.add_argument("--seed", type=_nonnegative_int, default=0, help="PRNG seed for stochastic methods (default 0)")
    p.add_argument("--objective", choices=("sum", "makespan"), default=None,
                   help="what to minimise: the total length or when the last agent is done "
                        "(default: the maps' file's, else sum)")
    p.add_argument("--workers", type=_positive_int, default=None,
                   help="processes for the classical solvers (ortools, pyvrp, exact; default 1)")
    p.add_argument("--plot", default=None, metavar="FILE.png", help="also draw one solved map")
    p.add_argument("--plot-index", type=_nonnegative_int, default=0, help="which instance --plot draws (default 0)")
    for flag in REMOVED:  # left out of --help, refused by name
        p.add_argument(flag, action=_Removed, nargs="?", default=argparse.SUPPRESS, help=argparse.SUPPRESS)
    p.set_defaults(func=cmd_solve)

    p = sub.add_parser("replan", help="re-make one map's plan mid-mission, with areas that arrived",
                       description="Cut PLAN at the moment T of the mission's clock (at unit speed; an agent "
                       "sets off at its ready time; a scan begun before T is finished by its agent), then plan "
                       "the areas not begun and the arrived ones from where the agents are free, back to their "
                       "homes, under MAP's objective. Prints the executed cost, the new plan's cost and the "
                       "mission's cost (their sum), and under makespan the mission's makespan.")
    p.add_argument("instances", metavar="MAP", help="one map: JSON, or an .npz of one map")
    p.add_argument("solutions", metavar="PLAN", help="the plan being flown: JSON routes or .npz")
    p.add_argument("--at", required=True, type=float, metavar="T", help="the moment T (>= 0)")
    p.add_argument("--add", default=None, metavar="NEW.json",
                   help='areas that arrived: {"centers": [[x, y], ...], "half_sizes": [r, ...]}')
    p.add_argument("--out", required=True, metavar="NEWPLAN",
                   help="the new plan: JSON routes if it ends in .json, else .npz")
    p.add_argument("--map-out", default=None, metavar="NEWMAP",
                   help="also write the new map (its areas: those not begun, then the arrived ones): "
                   "JSON if it ends in .json, else .npz")
    p.add_argument("--method", default=None, metavar="METHOD", help=f"as for solve (default {DEFAULT_METHOD})")
    p.add_argument("--checkpoint", default=None, metavar="DIR", help="as for solve")
    p.add_argument("--raw-modes", action="store_true", help="as for solve")
    p.add_argument("--seed", type=_nonnegative_int, default=0, help="as for solve")
    p.add_argument("--workers", type=_positive_int, default=None, help="as for solve")
    p.set_defaults(func=cmd_replan)

    p = sub.add_parser("serve", help="answer plans over HTTP from a warm process (POST /solve, /replan)",
                       description="Serve PROBLEM.md's JSON over HTTP: POST /solve (one map, optional "
                       '"method" and "seed"), POST /replan, GET /health (200 once the --warm sizes are '
                       "compiled), GET /methods, GET /openapi.json. SIGTERM or Ctrl-C finishes the requests in "
                       "flight and exits (armata_jax.service).")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default 127.0.0.1)")
    p.add_argument("--port", type=_nonnegative_int, default=8000, help="port (default 8000; 0: a free one)")
    p.add_argument("--warm", default=None, metavar="MxN[,MxN...]",
                   help="map sizes (agents x areas) to compile before /health answers 200, e.g. 5x40,8x72")
    p.add_argument("--method", default=None, metavar="METHOD",
                   help=f"the method of requests that name none (default {DEFAULT_METHOD}; as for solve)")
    p.add_argument("--checkpoint", default=None, metavar="DIR", help="as for solve")
    p.add_argument("--timeout", type=_positive_float, default=None, metavar="SECONDS",
                   help="seconds a request may wait for its plan (default 30)")
    p.add_argument("--max-areas", type=_positive_int, default=None, help="largest map taken (default 1000 areas)")
    p.add_argument("--max-agents", type=_positive_int, default=None, help="most agents taken (default 100)")
    p.set_defaults(func=cmd_serve, raw_modes=False, workers=None)  # solve's method checks, without its flags

    p = sub.add_parser("warm", help="compile the programs of some map sizes into the compilation cache",
                       description="Solve one random map of each size with METHOD, so that later calls "
                       "(armata solve, armata serve, armata_jax.solve) load the compiled programs from the "
                       "persistent compilation cache instead of compiling them (armata_jax.compile_cache).")
    p.add_argument("--sizes", required=True, metavar="MxN[,MxN...]", help="map sizes, e.g. 5x40,8x72")
    p.add_argument("--method", default=None, metavar="METHOD", help=f"as for solve (default {DEFAULT_METHOD})")
    p.add_argument("--checkpoint", default=None, metavar="DIR", help="as for solve")
    p.set_defaults(func=cmd_warm, raw_modes=False, workers=None)

    p = sub.add_parser("plot-run", help="plot a training run's learning curves",
                       description="Draw the per-epoch metrics of a training run (RUN_DIR/metrics.jsonl).")
    p.add_argument("run_dir", metavar="RUN_DIR")
    p.add_argument("--out", required=True, metavar="FILE.png")
    p.set_defaults(func=cmd_plot_run)

    p = sub.add_parser("compare-runs", help="plot several runs' validation cost against training time",
                       description="Draw the validation greedy cost of training runs against their "
                                   "cumulative epoch time, one line per run.")
    p.add_argument("runs", nargs="+", metavar="LABEL=RUN_DIR")
    p.add_argument("--start", type=float, default=None, metavar="COST",
                   help="the starting model's validation cost, drawn at time 0")
    p.add_argument("--until", type=float, default=None, metavar="MINUTES",
                   help="draw only the epochs that end within this many minutes")
    p.add_argument("--out", required=True, metavar="FILE.png")
    p.add_argument("--top", type=float, default=None, metavar="COST",
                   help="the highest validation cost drawn (a first epoch far above the rest would flatten them)")
    p.add_argument("--offset", action="append", default=[], metavar="LABEL=MINUTES",
                   help="minutes that count to a run before its first epoch (its label store's teacher "
                        "time): its line starts that far right; repeatable")
    p.set_defaults(func=cmd_compare_runs)
    return parser


# ---------------------------------------------------------------------- commands


def _generator():
    try:
        from armata_jax import generator
    except ImportError as e:  # pragma: no cover - only while the module is missing
        raise CLIError(f"the instance generator is not available ({e})") from None
    return generator


def cmd_generate(args) -> int:
    import jax

    from armata_jax import io

    generator = _generator()
    try:
        instances = generator.generate_batch(
            jax.random.PRNGKey(args.seed), args.m, args.n, args.count,
            swath=args.swath, return_to_start=not args.open, clusters=args.clusters,
        )
    except (ValueError, RuntimeError) as e:
        raise CLIError(f"cannot generate instances: {e}") from None
    io.save_instances(args.out, instances)
    layout = f", {args.clusters} clusters" if args.clusters else ""
    print(f"wrote {args.count} instances (m={args.m}, n={args.n}, seed={args.seed}{layout}) to {args.out}")
    return 0


def cmd_testsets(args) -> int:
    from armata_jax import io

    generator = _generator()
    names = list(generator.TEST_SETS) if not args.only else list(dict.fromkeys(args.only))
    unknown = [name for name in names if name not in generator.TEST_SETS]
    if unknown:
        raise CLIError(
            f"unknown test set(s) {', '.join(unknown)}; choose from {', '.join(generator.TEST_SETS)}",
            EXIT_INVALID,
        )
    os.makedirs(args.out, exist_ok=True)
    for name in names:
        spec = generator.TEST_SETS[name]
        path = os.path.join(args.out, f"test_{name}.npz")
        try:
            instances = generator.make_test_set(name)
        except (ValueError, RuntimeError) as e:
            raise CLIError(f"cannot generate test set {name}: {e}") from None
        io.save_instances(path, instances)
        print(f"wrote {path} ({spec.count} instances, m={spec.num_agents}, n={spec.num_areas}, seed={spec.seed})")
    return 0


@functools.lru_cache(maxsize=1)
def _evaluator():
    import jax

    from armata_jax import problem

    return jax.jit(jax.vmap(problem.evaluate))  # one program per shape, shared by every command


def _evaluate(instances, solution) -> tuple[np.ndarray, np.ndarray]:
    """(cost (B,), makespan (B,)) with problem.evaluate, vmapped and jitted."""
    cost, span = _evaluator()(instances, solution)
    return np.asarray(cost, np.float64), np.asarray(span, np.float64)


def refuse_overwrite(inputs: dict[str, str], outputs: dict[str, str]) -> None:
    """``CLIError`` if an output names an input file, or another output, by any path.

    ``inputs`` and ``outputs`` map what the user gave (``"MAPS"``, ``"--out"``) to paths."""
    earlier: dict[str, str] = {}
    for flag, path in outputs.items():
        for others, kind in ((inputs, "the input"), (earlier, "also the output")):
            for what, other in others.items():
                if checks.same_file(path, other):
                    raise CLIError(
                        f"{flag} {path} is {kind} {what} ({other}): choose another path "
                        "(nothing was computed or written)",
                        EXIT_INVALID,
                    )
        earlier[flag] = path


def cmd_score(args) -> int:
    from armata_jax import io

    instances, _ = io.read_instances(args.instances)
    solution, stored_cost, seconds, kind = io.read_solutions(args.solutions, instances)
    cost, span = _evaluate(instances, solution)
    stored_span = io.stored_makespan(args.solutions) if kind == "npz" else None
    for what, stored, computed in (("cost", stored_cost, cost), ("makespan", stored_span, span)):
        if stored is None:
            continue
        stored = np.asarray(stored, np.float64)
        off = np.abs(stored - computed) > COST_RTOL * np.maximum(np.abs(computed), 1e-12)
        if off.any():
            b = int(np.flatnonzero(off)[0])
            print(
                f"{PROG}: warning: {args.solutions}: stored {what} of instance {b} ({stored[b]:.6f}) differs "
                f"from the recomputed {computed[b]:.6f} ({int(off.sum())} of {off.size} instances differ "
                f"by more than {COST_RTOL:g} relative)",
                file=sys.stderr,
            )
    if args.json:
        out = {
            "count": int(cost.size),
            "cost": cost.tolist(),
            "makespan": span.tolist(),
            "mean_cost": float(cost.mean()),
            "mean_makespan": float(span.mean()),
            "objective": instances.objective,
        }
        if seconds is not None:
            out["seconds"] = np.asarray(seconds, np.float64).tolist()
            out["mean_seconds"] = float(np.mean(seconds))
        print(json.dumps(out))
    else:
        lines = [f"instance {b}: cost {c:.6f} makespan {s:.6f}" for b, (c, s) in enumerate(zip(cost, span))]
        summary = f"mean over {cost.size} instances: cost {cost.mean():.6f} makespan {span.mean():.6f}"
        if instances.objective != "sum":
            summary += f" (objective {instances.objective})"
        if seconds is not None:
            summary += f" seconds {float(np.mean(seconds)):.6g}"
        print("\n".join(lines + [summary]))
    return 0


def _solve_method(args):
    """The parsed method of ``armata solve`` (``pipeline.Method``; also of
    ``replan``, ``serve`` and ``warm``), checked against the other options
    before any work."""
    from armata_jax import pipeline

    text = args.method or DEFAULT_METHOD
    try:
        method = pipeline.parse_method(text)
    except ValueError as e:
        raise CLIError(str(e), EXIT_INVALID) from None
    if method.kind != "model" and (args.checkpoint or args.raw_modes):
        raise CLIError(f"--checkpoint and --raw-modes apply to the model's methods, not {method.name}",
                       EXIT_INVALID)
    if args.raw_modes and not method.raw:
        try:
            method = dataclasses.replace(method, raw=True)  # checked as any method is
        except ValueError as e:
            raise CLIError(f"--raw-modes: {e}", EXIT_INVALID) from None
    if args.workers is not None and method.kind not in ("solver", "exact"):
        raise CLIError(f"--workers applies to the classical solvers (ortools, pyvrp, exact), not {method.name}",
                       EXIT_INVALID)
    return method


def _load_model(args, objective: str = "sum"):
    """``(model, label)`` for a model method (no ``--checkpoint``: the shipped
    model for ``objective``); ``CLIError`` for a missing or corrupt model."""
    from armata_jax import inference

    try:
        model = inference.load_model(args.checkpoint, objective)
    except (FileNotFoundError, ValueError) as e:
        raise CLIError(f"--checkpoint: {e}", EXIT_INVALID) from None
    if args.checkpoint is not None:
        return model, args.checkpoint
    return model, "the shipped model"


def cmd_solve(args) -> int:
    import jax

    from armata_jax import io, pipeline, problem

    method = _solve_method(args)
    outputs = {"--out": args.out}
    if args.plot is not None:
        outputs["--plot"] = args.plot
    refuse_overwrite({"MAPS": args.instances}, outputs)
    instances, _ = io.read_instances(args.instances)
    instances = problem.with_objective(instances, args.objective)
    model = None
    if method.kind == "model":
        model, name = _load_model(args, instances.objective)
        label = f"{name} ({method.decoder}{'+raw' if method.raw else ''})"
    elif method.kind == "solver":
        label = f"{method.arg} ({method.seconds:g} s per map)"
    else:
        label = method.arg if method.kind == "exact" else f"heuristic:{method.arg}"
    count = int(instances.half_sizes.shape[0])
    as_json = args.out.lower().endswith(".json")
    if as_json and count != 1:
        raise CLIError(f"--out {args.out}: JSON routes hold one map's plan, but {args.instances} holds "
                       f"{count} maps; write .npz solutions instead", EXIT_INVALID)
    if args.plot is not None and args.plot_index >= count:
        raise CLIError(f"--plot-index {args.plot_index} is out of range for {count} instances", EXIT_INVALID)
    try:
        solved = pipeline.solve(method, instances, model=model, key=jax.random.PRNGKey(args.seed),
                                workers=args.workers or 1, compile_apart=True, bucket=True)
    except ValueError as e:  # e.g. too many areas for the exact solver
        raise CLIError(f"--method {method.name}: {e}", EXIT_INVALID) from None
    except RuntimeError as e:
        raise CLIError(str(e)) from None
    solution, seconds = solved.solution, solved.seconds
    label += solved.steps
    cost, span = _evaluate(instances, solution)
    try:
        if as_json:
            first = jax.tree_util.tree_map(lambda x: x[0], solution)
            io.save_solution_json(args.out, first, float(cost[0]), float(span[0]),
                                  num_agents=int(instances.agents.shape[-2]))
        else:
            io.save_solutions(args.out, solution, cost, seconds, instances=instances, makespan=span)
    except io.InvalidInputError as e:
        raise CLIError(f"{label} produced an invalid solution: {e}") from None
    compiled = f" after {solved.compile_seconds:.2f} s compilation" if solved.compile_seconds > 0 else ""
    where = "" if method.kind in ("solver", "exact") and method.refine is None else f" on {solved.threads} threads"
    print(
        f"solved {count} instances with {label}{_under(instances)}: mean cost {cost.mean():.6f}; "
        f"mean makespan {span.mean():.6f}; "
        f"{solved.wall:.3f} s ({seconds.mean():.3g} core-s per map{where}){compiled}; wrote {args.out}"
    )
    if args.plot is not None:
        from armata_jax import plot

        pick = lambda tree: jax.tree_util.tree_map(lambda x: x[args.plot_index], tree)
        plot.plot_solution(pick(instances), pick(solution), args.plot,
                           title=f"instance {args.plot_index}, {label}\ncost {float(cost[args.plot_index]):.3f}, "
                                 f"makespan {float(span[args.plot_index]):.3f}")
        print(f"drew instance {args.plot_index} to {args.plot}")
    return 0


def _under(instances) -> str:
    """`` under makespan`` when that is the maps' objective (the default says nothing)."""
    return "" if instances.objective == "sum" else f" under {instances.objective}"


def cmd_replan(args) -> int:
    import jax

    from armata_jax import io, replan

    method = _solve_method(args)
    outputs = {"--out": args.out}
    if args.map_out is not None:
        outputs["--map-out"] = args.map_out
    inputs = {"MAP": args.instances, "PLAN": args.solutions}
    if args.add is not None:
        inputs["--add"] = args.add
    refuse_overwrite(inputs, outputs)
    instances, _ = io.read_instances(args.instances)
    if int(instances.half_sizes.shape[0]) != 1:
        raise CLIError(f"{args.instances} holds {int(instances.half_sizes.shape[0])} maps; replan takes one",
                       EXIT_INVALID)
    model = _load_model(args, instances.objective)[0] if method.kind == "model" else None
    plan = io.read_solutions(args.solutions, instances)[0]
    arrived = None if args.add is None else io.load_areas(args.add)
    try:
        result = replan.replan(instances, plan, args.at, arrived, method, model=model,
                               key=jax.random.PRNGKey(args.seed), workers=args.workers or 1)
    except io.InvalidInputError:
        raise
    except ValueError as e:  # e.g. too many areas for the exact solver
        raise CLIError(f"--method {method.name}: {e}", EXIT_INVALID) from None
    except RuntimeError as e:
        raise CLIError(str(e)) from None
    cut = result.split
    # Under "makespan" the mission's figure is its makespan (the new map carries the clock in ready).
    span_note = (f"; mission makespan {result.mission_makespan:.6f}" if cut.instance.objective == "makespan"
                 else "")
    print(f"at T={cut.at:g}: executed cost {cut.executed_cost:.6f}; {len(cut.left)} areas not begun, "
          f"{cut.num_arrived} arrived")
    if result.solution is None:
        print(f"no area is left: the flights home cost {result.cost:.6f}; mission cost {result.mission_cost:.6f}"
              f"{span_note}; wrote nothing")
        return 0
    new = jax.tree_util.tree_map(lambda x: x[None], cut.instance)
    solution = jax.tree_util.tree_map(lambda x: x[None], result.solution)
    cost, span = _evaluate(new, solution)
    if args.map_out is not None:
        (io.save_instance(args.map_out, cut.instance) if args.map_out.lower().endswith(".json")
         else io.save_instances(args.map_out, new))
    if args.out.lower().endswith(".json"):
        io.save_solution_json(args.out, result.solution, float(cost[0]), float(span[0]),
                              num_agents=int(new.agents.shape[-2]))
    else:
        io.save_solutions(args.out, solution, cost, np.array([result.seconds]), instances=new)
    wrote = args.out if args.map_out is None else f"{args.out} and {args.map_out}"
    print(f"new plan ({method.name}): cost {result.cost:.6f} ({result.seconds:.3g} core-s); "
          f"mission cost {result.mission_cost:.6f}{span_note}; wrote {wrote}")
    return 0


def _sizes(text: str, flag: str) -> list[tuple[int, int]]:
    from armata_jax import service

    try:
        return service.parse_sizes(text)
    except ValueError as e:
        raise CLIError(f"{flag}: {e}", EXIT_INVALID) from None


def cmd_serve(args) -> int:
    from armata_jax import compile_cache, service

    warm = _sizes(args.warm, "--warm")
    method = _solve_method(args).name
    limits = service.Limits()
    changes = {k: v for k, v in (("timeout", args.timeout), ("max_areas", args.max_areas),
                                 ("max_agents", args.max_agents)) if v is not None}
    limits = dataclasses.replace(limits, **changes)
    model = _load_model(args)[0]
    cache = compile_cache.current()

    def listening(url: str) -> None:
        sizes = f"; compiling {args.warm} before /health answers 200" if warm else ""
        print(f"armata serve: listening on {url} (default method {method}; compilation cache "
              f"{cache or 'off'}{sizes})", flush=True)

    try:
        service.serve(model, host=args.host, port=args.port, method=method, warm=warm, limits=limits,
                      on_listen=listening, makespan_model=model if args.checkpoint else None)
    except ValueError as e:
        raise CLIError(str(e), EXIT_INVALID) from None
    print("armata serve: stopped", flush=True)
    return 0


def cmd_warm(args) -> int:
    import time

    from armata_jax import api, buckets, compile_cache

    sizes = _sizes(args.sizes, "--sizes")
    if not sizes:
        raise CLIError("--sizes: give at least one MxN size", EXIT_INVALID)
    method = _solve_method(args).name
    model = _load_model(args)[0]
    for m, n in sizes:
        began = time.perf_counter()
        try:
            api.solve(api.generate(num_agents=m, num_areas=n, count=1, seed=0), method, model=model)
        except ValueError as e:
            raise CLIError(f"--method {method}: {e}", EXIT_INVALID) from None
        size = buckets.bucket(m, n)
        print(f"{m}x{n}: {method} ready in {time.perf_counter() - began:.2f} s "
              f"(programs of the bucket {size[0]}x{size[1]})", flush=True)
    print(f"compilation cache: {compile_cache.current() or 'off (nothing kept)'}")
    return 0


def cmd_plot_run(args) -> int:
    from armata_jax import plot

    refuse_overwrite({"RUN_DIR": os.path.join(args.run_dir, "metrics.jsonl")}, {"--out": args.out})
    try:
        plot.plot_learning_curves(args.run_dir, args.out)
    except ValueError as e:
        raise CLIError(str(e)) from None
    print(f"wrote {args.out}")
    return 0


def cmd_compare_runs(args) -> int:
    from armata_jax import plot

    runs = {}
    for item in args.runs:
        label, sep, run_dir = item.rpartition("=")  # labels may hold "=", run dirs rarely do
        if not sep or not label or not run_dir:
            raise CLIError(f"{item!r} is not of the form LABEL=RUN_DIR")
        runs[label] = run_dir
    offsets = {}
    for item in args.offset:
        label, sep, text = item.rpartition("=")
        try:
            minutes = float(text)
        except ValueError:
            minutes = float("nan")
        if not sep or not label or not minutes >= 0.0:  # also refuses nan
            raise CLIError(f"--offset {item!r} is not of the form LABEL=MINUTES (minutes >= 0)")
        offsets[label] = minutes
    refuse_overwrite({f"run {label}": os.path.join(d, "metrics.jsonl") for label, d in runs.items()},
                     {"--out": args.out})
    try:
        plot.plot_runs_against_time(runs, args.out, args.start, until=args.until, top=args.top,
                                    offsets=offsets)
    except ValueError as e:
        raise CLIError(str(e)) from None
    print(f"wrote {args.out}")
    return 0


# -------------------------------------------------------------------------- main


def _error(message: str) -> None:
    print(f"{PROG}: error: {' '.join(str(message).split())}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the ``armata`` command with ``argv`` (default ``sys.argv[1:]``); return the exit status."""
    from armata_jax.io import InvalidInputError

    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.func not in (cmd_plot_run, cmd_compare_runs):
            from armata_jax import compile_cache

            compile_cache.enable()
        return args.func(args)
    except SystemExit as e:  # --help / --version
        return e.code if isinstance(e.code, int) else (0 if e.code is None else EXIT_FAILURE)
    except CLIError as e:
        _error(e)
        return e.code
    except InvalidInputError as e:
        _error(e)
        return EXIT_INVALID
    except ImportError as e:  # a missing extra: its message names the pip install
        _error(e)
        return EXIT_FAILURE
    except OSError as e:
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        _error(f"{where}{e.strerror or e}")
        return EXIT_FAILURE
    except KeyboardInterrupt:
        _error("interrupted")
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
