"""Where a jitted program's time goes on the CPU, by op class.

    python benchmarks/profile_ops.py [--parts sample,sample8,augment8,train,greedy_paper,paper_train] [--top 0]

``sample8``: the method ``sample:8``'s decoding (``strategies.best_of``) on 32
(8, 72) maps with the shipped model; ``augment8``: ``augment:8``'s on 32
(12, 120) maps.

Runs the program once to compile and warm up, once under ``jax.profiler.trace``,
then reads the trace back (``jax.profiler.ProfileData``): XLA's CPU runtime
records one event per executed thunk (a fusion, a dot, a copy, ...). Each event
is classified by what its optimised HLO instruction contains (a fusion is
classified by the ops fused into it, the most expensive kind first) and by
whether it runs inside a loop body. Times are exclusive (a while loop's own
event minus the thunks it ran) and summed over the two worker threads, so the
total is CPU time, not wall time.

Classes: ``matmul`` (dot, YNNPACK fusions), ``gather`` (gather, dynamic-slice),
``scatter`` (scatter, dynamic-update-slice), ``softmax/reduce`` (exp, log,
reduce), ``copy/transpose``, ``elementwise`` (the rest of loop fusions),
``rng``, ``loop overhead`` (while/conditional bookkeeping, thunk executor).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import glob
import re
import sys
import tempfile
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))

_COMP = re.compile(r"^(?:ENTRY )?%?([\w.\-]+) .*\{\s*$")
_INSTR = re.compile(r"^\s*(?:ROOT )?%?([\w.\-]+) = [^=]*? ([a-z][\w\-]*)\(")
_CALLS = re.compile(r"(?:calls|body|condition|to_apply)=%?([\w.\-]+)|branch_computations=\{([^}]*)\}")

ORDER = ["matmul", "top-k", "scatter", "gather", "softmax/reduce", "copy/transpose", "rng", "elementwise"]


def parse_hlo(text: str):
    """``(instr -> (opcode, computation, called computations), computation -> [instrs])``."""
    instrs, comps, current = {}, collections.defaultdict(list), None
    for line in text.splitlines():
        line = re.sub(r"/\*.*?\*/", "", line)
        m = _COMP.match(line)
        if m and not line[0].isspace():
            current = m.group(1)
            continue
        m = _INSTR.match(line)
        if m and current is not None:
            name, op = m.group(1), m.group(2)
            called = []
            for c in _CALLS.finditer(line):
                group = c.group(1) or c.group(2)
                called += [x.strip().lstrip("%") for x in group.split(",") if x.strip()]
            instrs[name] = (op, current, called)
            comps[current].append(name)
    return instrs, comps


def _ops_in(comp: str, instrs, comps, seen=None) -> set[str]:
    seen = set() if seen is None else seen
    if comp in seen:
        return set()
    seen.add(comp)
    ops = set()
    for name in comps.get(comp, []):
        op, _, called = instrs[name]
        ops.add(op)
        for c in called:
            ops |= _ops_in(c, instrs, comps, seen)
    return ops


def classify(name: str, instrs, comps) -> str:
    if name.startswith("ynn_fusion") or name.startswith("dot"):
        return "matmul"
    if name.startswith("custom-call"):
        return "top-k"
    if name not in instrs:
        return "loop overhead"
    op, _, called = instrs[name]
    ops = {op}
    if op == "fusion":
        ops = set()
        for c in called:
            ops |= _ops_in(c, instrs, comps)
        ops -= {"parameter", "bitcast", "constant", "tuple", "get-tuple-element"}
    if op in ("while", "conditional", "call"):
        return "loop overhead"
    if ops & {"dot", "convolution", "custom-call"}:
        return "matmul"
    if ops & {"scatter", "dynamic-update-slice"}:
        return "scatter"
    if ops & {"gather", "dynamic-slice"}:
        return "gather"
    if ops & {"exponential", "log", "reduce", "reduce-window", "sort"}:
        return "softmax/reduce"
    if ops & {"rng", "rng-bit-generator", "rng-get-and-update-state"} or "threefry" in name:
        return "rng"
    if ops <= {"copy", "transpose", "broadcast", "reshape"}:
        return "copy/transpose"
    return "elementwise"


def loop_bodies(instrs) -> set[str]:
    """Computations run by a while loop (its body, transitively)."""
    bodies = set()
    for op, _, called in instrs.values():
        if op == "while":
            bodies.update(called)
    changed = True
    while changed:
        changed = False
        for name, (op, comp, called) in instrs.items():
            if comp in bodies and op in ("while", "call", "conditional"):
                for c in called:
                    if c not in bodies:
                        bodies.add(c)
                        changed = True
    return bodies


@dataclasses.dataclass
class Profile:
    wall_s: float
    by_class: dict  # (in_loop, class) -> seconds
    by_op: dict  # name -> (count, seconds, class, in_loop)


def profile(fn, *args) -> Profile:
    """Trace one call of ``fn`` (already jitted) on ``args``; exclusive CPU time by class."""
    compiled = fn.lower(*args).compile()
    instrs, comps = parse_hlo(compiled.as_text())
    bodies = loop_bodies(instrs)
    jax.block_until_ready(compiled(*args))
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            start = time.perf_counter()
            jax.block_until_ready(compiled(*args))
            wall = time.perf_counter() - start
        path = glob.glob(d + "/**/*.xplane.pb", recursive=True)[0]
        data = jax.profiler.ProfileData.from_file(path)
    by_class, by_op = collections.Counter(), {}
    for plane in data.planes:
        if plane.name != "/host:CPU":
            continue
        for line in plane.lines:
            if not line.name.startswith("tf_XLAEigen"):
                continue
            events = sorted(line.events, key=lambda e: (e.start_ns, -e.duration_ns))
            # Exclusive time: subtract each event's direct children.
            child_time = collections.Counter()
            stack = []
            for i, e in enumerate(events):
                while stack and events[stack[-1]].end_ns <= e.start_ns:
                    stack.pop()
                if stack:
                    child_time[stack[-1]] += e.duration_ns
                stack.append(i)
            for i, e in enumerate(events):
                own = (e.duration_ns - child_time[i]) * 1e-9
                name = e.name
                cls = classify(name, instrs, comps)
                in_loop = name in instrs and instrs[name][1] in bodies
                by_class[(in_loop, cls)] += own
                count, total, _, _ = by_op.get(name, (0, 0.0, cls, in_loop))
                by_op[name] = (count + 1, total + own, cls, in_loop)
    return Profile(wall, dict(by_class), by_op)


def print_profile(label: str, p: Profile, top: int = 0) -> None:
    total = sum(p.by_class.values())
    print(f"\n### {label}: {p.wall_s * 1e3:.1f} ms wall, {total * 1e3:.1f} ms CPU in thunks\n")
    print("| op class | in the decode loop (ms) | outside (ms) | share |")
    print("|---|---:|---:|---:|")
    for cls in ORDER + ["loop overhead"]:
        a, b = p.by_class.get((True, cls), 0.0), p.by_class.get((False, cls), 0.0)
        if a + b > 0:
            print(f"| {cls} | {a * 1e3:.1f} | {b * 1e3:.1f} | {100 * (a + b) / total:.0f}% |")
    if top:
        print(f"\n| top {top} thunks | count | ms | class | in loop |")
        print("|---|---:|---:|---|---|")
        for name, (c, t, cls, loop) in sorted(p.by_op.items(), key=lambda x: -x[1][1])[:top]:
            print(f"| {name} | {c} | {t * 1e3:.1f} | {cls} | {loop} |")


def main() -> None:
    import bench_speed as bs
    from armata_jax import decoding, generator
    from armata_jax.nn import ModelConfig, init_params

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parts", default="sample,greedy_paper,train")
    parser.add_argument("--top", type=int, default=0)
    args = parser.parse_args()
    for part in args.parts.split(","):
        if part == "sample":
            variables, config = bs.shipped()
            maps = generator.make_test_set("m8_n72", 256)
            fn = jax.jit(lambda v, i, k: decoding.sample(v, config, i, k).cost)
            p = profile(fn, variables, maps, jax.random.PRNGKey(1))
            label = "sample, stage-2 model, 256 x (8, 72)"
        elif part in ("sample8", "augment8"):
            from armata_jax import inference, strategies

            variables, config = inference.shipped()
            set_name, knobs = ("m8_n72", dict(samples=8, temperature=0.5)) if part == "sample8" else (
                "m12_n120", dict(augment=8))
            maps = generator.make_test_set(set_name, 32)
            fn = jax.jit(lambda v, i, k: strategies.best_of(v, config, i, k, **knobs)[1])
            p = profile(fn, variables, maps, jax.random.PRNGKey(1))
            label = {"sample8": "sample:8 (best_of), shipped model, 32 x 8 = 256 x (8, 72)",
                     "augment8": "augment:8 (best_of), shipped model, 32 x 8 = 256 x (12, 120)"}[part]
        elif part == "greedy_paper":
            config = ModelConfig()
            maps = generator.make_test_set("m8_n72", 1)
            variables = init_params(jax.random.PRNGKey(0), config, maps)
            fn = jax.jit(lambda v, i: decoding.greedy(v, config, i).cost)
            p = profile(fn, variables, maps)
            label = "greedy, paper-size model, 1 x (8, 72)"
        elif part in ("train", "paper_train"):
            step, ts, maps = bs.train_setup(part)
            p = profile(step, ts, maps, jax.random.PRNGKey(2))
            label = {"train": "REINFORCE step, shipped recipe, 256 x (8, 72)",
                     "paper_train": "REINFORCE step, paper-size model, 128 x (5, 40)"}[part]
        else:
            raise SystemExit(f"unknown part {part!r}")
        print_profile(label, p, args.top)


if __name__ == "__main__":
    main()
