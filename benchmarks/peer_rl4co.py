"""Peer benchmark: rl4co's Attention Model (AM) on rl4co's mTSP environment (PyTorch, CPU).

    bash benchmarks/peer_rl4co.sh [--sizes 5x40,8x72] [--repeats 3] [--baselines shared,shared_repeat,rollout]

Runs inside its own virtual environment (``.peer_venv/``, made by
``benchmarks/peer_rl4co.sh``) and never imports ``armata_jax``.

What is measured, for each ``(m, n)``:

- the AM policy at rl4co's default size (``AttentionModelPolicy(env_name="mtsp")``:
  embed_dim 128, 3 encoder layers, 8 heads, batch norm, FF 512), its parameter count;
- ``train``: one full REINFORCE step in a plain PyTorch loop (no Lightning
  Trainer): ``env.reset``, rl4co's policy forward with ``decode_type="sampling"``,
  the baseline, rl4co's own loss (``REINFORCE.calculate_loss``:
  ``-((reward - bl_val) * log_likelihood).mean()``), ``loss.backward()``, an Adam
  step (lr 1e-4, rl4co's default). ``--batch`` (default 128) is the number of
  SOLUTIONS per step, so samples/s = solutions/s:

  * ``shared``: rl4co's ``SharedBaseline`` (POMO-style: the baseline is the mean
    reward of the K = ``--num-samples`` (default 8) samples of the same instance)
    on ``batch / K`` instances (16 x 8 = 128), through rl4co's multi-sample path
    ``policy(..., decode_type="sampling", num_samples=K)``, which encodes each
    instance once and decodes it K times.
  * ``shared_repeat``: the same baseline and loss, but each instance repeated K
    times with ``rl4co.utils.ops.batchify`` before the policy (plain sampling of
    ``batch`` rows), so the encoder runs K times per instance: what works on an
    unpatched rl4co 0.7.0 (see below).
  * ``rollout``: rl4co's greedy-rollout baseline (``RolloutBaseline``, the AM
    default; the 1-epoch exponential warm-up of ``"rollout"`` is skipped): a frozen
    copy of the policy decodes the same ``batch`` instances greedily under
    ``torch.inference_mode()`` (what ``RolloutBaseline.rollout`` does), one
    sample per instance; the greedy rollout is inside the timed step.

- ``greedy``: the policy in eval mode under ``torch.no_grad()``,
  ``decode_type="greedy"``, on batches of 1 and of 256 maps: ms per map.

Problem and objective (rl4co's ``MTSPEnv``): ``MTSPGenerator(num_loc=n,
min_num_agents=m, max_num_agents=m)``. ``num_loc`` counts the depot (node 0), so
there are n - 1 cities (``--cities-exclude-depot`` uses num_loc = n + 1, i.e. n
cities). All salesmen start and end at the one depot; a salesman may be left
unused. ``MTSPEnv`` offers ``cost_type="minmax"`` (its default: the longest
tour) and ``"sum"``, but rl4co 0.7.0's ``"sum"`` crashes
(``actions.unsqueeze(-1).expand_as(locs)`` needs len(actions) == num_loc, while
an mTSP action sequence also holds the depot returns). ``--objective sum`` (the
default) therefore uses a subclass of ``MTSPEnv`` whose ``_get_reward`` is the
intended sum of tour lengths, computed with rl4co's ``get_tour_length`` on
``[depot] + actions`` (every tour closed at the depot); ``--objective minmax``
uses rl4co's env unmodified. The reward is computed once per rollout, so the
objective does not change the timings measurably.

rl4co 0.7.0 fixes (monkey-patched at start, always): ``MTSPContext`` crashes (1)
on a batch of ONE map (``_cur_node_embedding`` calls ``.squeeze()``, which drops
the batch dim), and (2) on the ``[batch, K]`` state of the multi-sample path
(``_distance_from_depot`` gathers along dim 1 instead of the node dim). The
patched methods drop that ``.squeeze()`` and gather along ``dim=td.dim()``; they
compute exactly what the originals do wherever those ran (batch > 1, one sample).

Timing: ``--warmup`` (2) untimed steps, then ``--repeats`` (3) timed ones;
best and median are printed, throughput is from the best.
torch.set_num_threads(``--threads``, default 2).
"""

from __future__ import annotations

import argparse
import copy
import logging
import os
import platform
import statistics
import sys
import time
import warnings

warnings.filterwarnings("ignore")  # Lightning's save_hyperparameters notes, etc.

import torch  # noqa: E402

import rl4co  # noqa: E402
from rl4co.envs import MTSPEnv  # noqa: E402
from rl4co.envs.routing.mtsp.generator import MTSPGenerator  # noqa: E402
from rl4co.models import AttentionModel  # noqa: E402
from rl4co.models.nn.env_embeddings import context as env_context  # noqa: E402
from rl4co.utils.ops import batchify, gather_by_index, get_tour_length, unbatchify  # noqa: E402

assert "armata_jax" not in sys.modules
logging.getLogger("rl4co").setLevel(logging.ERROR)


class MTSPSumEnv(MTSPEnv):
    """rl4co's MTSPEnv with a working ``cost_type="sum"``: minus the total length of all tours."""

    def _get_reward(self, td, actions=None):
        # The sequence starts at the depot (node 0, never the first action); get_tour_length
        # closes it from the last action back to the depot. Depot returns split the tours.
        seq = torch.cat([torch.zeros_like(actions[:, :1]), actions], dim=1)
        return -get_tour_length(gather_by_index(td["locs"], seq, squeeze=False))


def _cur_node_embedding_fixed(self, embeddings, td):
    """MTSPContext._cur_node_embedding without the extra ``.squeeze()`` that drops a batch of 1."""
    return gather_by_index(embeddings, td["current_node"])


def _distance_from_depot_fixed(self, td):
    """MTSPContext._distance_from_depot, gathering along the node dim also for a [batch, K] state."""
    cur_loc = gather_by_index(td["locs"], td["current_node"], dim=td.dim())
    return torch.norm(cur_loc - td["locs"][..., 0, :], dim=-1)


def patch_mtsp_context() -> None:
    """Two one-line fixes of rl4co 0.7.0's MTSPContext; identical results wherever it did not crash."""
    env_context.MTSPContext._cur_node_embedding = _cur_node_embedding_fixed
    env_context.MTSPContext._distance_from_depot = _distance_from_depot_fixed


def make_env(m: int, num_loc: int, objective: str) -> MTSPEnv:
    gen = MTSPGenerator(num_loc=num_loc, min_num_agents=m, max_num_agents=m)
    if objective == "sum":
        return MTSPSumEnv(generator=gen, cost_type="sum")
    return MTSPEnv(generator=gen, cost_type="minmax")


BASELINE_LABELS = {
    "shared": "shared, num_samples=K",
    "shared_repeat": "shared, instances repeated K x",
    "rollout": "greedy rollout",
}


def timed(fn, warmup: int, repeats: int) -> list[float]:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return times


def check_tours(actions: torch.Tensor, num_loc: int, m: int) -> None:
    """Every city visited exactly once and at most m tours (m - 1 depot returns inside)."""
    counts = torch.zeros(actions.shape[0], num_loc, dtype=torch.long)
    counts.scatter_add_(1, actions, torch.ones_like(actions))
    assert bool((counts[:, 1:] == 1).all()), "a city is not visited exactly once"
    # Depot returns before the last city visited = tours - 1.
    pos = torch.arange(actions.shape[1])
    last_city = (pos * (actions != 0)).max(1, keepdim=True).values
    returns = ((actions == 0) & (pos < last_city)).sum(1)
    assert bool((returns <= m - 1).all()), "more than m tours"


def bench_train(model, env, m, num_loc, baseline, args) -> dict:
    policy = model.policy
    policy.train()
    optimizer = torch.optim.Adam(policy.parameters(), lr=1e-4)
    k = 1 if baseline == "rollout" else args.num_samples
    if args.batch % k:
        raise SystemExit(f"--batch {args.batch} is not a multiple of --num-samples {k}")
    instances = args.batch // k
    batches = [env.generator(batch_size=[instances]) for _ in range(args.warmup + args.repeats)]
    it = iter(range(len(batches)))
    bl_policy = None
    if baseline == "rollout":
        bl_policy = copy.deepcopy(policy).eval()  # RolloutBaseline._update_policy + rollout()

    def step():
        data = batches[next(it)]
        if baseline in ("shared", "shared_repeat"):
            if baseline == "shared":  # rl4co's multi-sample path: one encoding per instance
                td = env.reset(data)
                out = policy(td, env, phase="train", decode_type="sampling", num_samples=k)
            else:  # each instance repeated K times: K encodings per instance
                td = env.reset(batchify(data, k))
                out = policy(td, env, phase="train", decode_type="sampling")
            reward = unbatchify(out["reward"], k)  # [instances, K]
            ll = unbatchify(out["log_likelihood"], k)
            out = model.calculate_loss(td, data, out, reward, ll)  # SharedBaseline: mean over K
        else:
            with torch.inference_mode():
                bl_val = bl_policy(env.reset(data.clone()), env, decode_type="greedy")["reward"]
            bl_val = bl_val.clone()
            td = env.reset(data)
            out = policy(td, env, phase="train", decode_type="sampling")
            out = model.calculate_loss(td, {"extra": bl_val}, out)  # reward - greedy reward
        optimizer.zero_grad(set_to_none=True)
        out["loss"].backward()
        optimizer.step()
        assert torch.isfinite(out["loss"]).item()

    times = timed(step, args.warmup, args.repeats)
    best = min(times)
    return {"baseline": baseline, "instances": instances, "k": k, "best": best,
            "median": statistics.median(times), "solutions_s": args.batch / best,
            "instances_s": instances / best}


def bench_greedy(model, env, m, num_loc, batch, args) -> dict:
    policy = model.policy
    policy.eval()
    data = env.generator(batch_size=[batch])
    result = {}

    def run():
        with torch.no_grad():
            result["out"] = policy(env.reset(data.clone()), env, phase="test", decode_type="greedy")

    # Batch 1 is cheap and noisy: a few more timed runs.
    repeats = args.repeats * (5 if batch == 1 else 1)
    times = timed(run, max(1, args.warmup), repeats)
    check_tours(result["out"]["actions"], num_loc, m)
    best = min(times)
    return {"batch": batch, "best": best, "median": statistics.median(times),
            "ms_map": 1e3 * best / batch, "cost": -result["out"]["reward"].mean().item()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="5x40,8x72", help="comma-separated MxN (m agents, n = num_loc)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--batch", type=int, default=128, help="solutions per training step")
    parser.add_argument("--num-samples", type=int, default=8, help="K of the shared baseline")
    parser.add_argument("--baselines", default="shared,shared_repeat,rollout")
    parser.add_argument("--objective", choices=("sum", "minmax"), default="sum")
    parser.add_argument("--greedy-batches", default="1,256")
    parser.add_argument("--cities-exclude-depot", action="store_true",
                        help="num_loc = n + 1 (n cities plus the depot) instead of num_loc = n")
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    patch_mtsp_context()
    baselines = [b for b in args.baselines.split(",") if b]
    for b in baselines:
        if b not in BASELINE_LABELS:
            raise SystemExit(f"unknown baseline {b!r} ({', '.join(BASELINE_LABELS)})")
    load0 = os.getloadavg()
    import tensordict
    import torchrl
    print(f"# rl4co {rl4co.__version__}, torch {torch.__version__}, tensordict {tensordict.__version__}, "
          f"torchrl {torchrl.__version__}, python {platform.python_version()}; "
          f"{torch.get_num_threads()} torch threads, {os.cpu_count()} CPUs")
    print(f"# objective: {'sum of tour lengths (fixed MTSPEnv sum)' if args.objective == 'sum' else 'minmax (rl4co default)'}; "
          f"num_loc = {'n + 1' if args.cities_exclude_depot else 'n'} (includes the depot); "
          f"shared baseline: K = {args.num_samples}; MTSPContext patched (2 one-line fixes); "
          f"load avg at start {tuple(round(x, 2) for x in load0)}", flush=True)

    train_rows, greedy_rows = [], []
    for size in args.sizes.split(","):
        m, n = (int(x) for x in size.lower().split("x"))
        num_loc = n + 1 if args.cities_exclude_depot else n
        env = make_env(m, num_loc, args.objective)
        for b in baselines:
            torch.manual_seed(args.seed)
            model = AttentionModel(env, baseline="shared" if b.startswith("shared") else "rollout")  # default policy: AttentionModelPolicy(env_name="mtsp")
            params = sum(p.numel() for p in model.policy.parameters())
            r = bench_train(model, env, m, num_loc, b, args)
            r.update(m=m, n=n, num_loc=num_loc, params=params)
            train_rows.append(r)
            print(f"# train ({m}, {n}) {b}: best {r['best'] * 1e3:.0f} ms, {r['solutions_s']:.0f} solutions/s",
                  flush=True)
        torch.manual_seed(args.seed)
        model = AttentionModel(env, baseline="shared")
        params = sum(p.numel() for p in model.policy.parameters())
        for batch in (int(x) for x in args.greedy_batches.split(",")):
            r = bench_greedy(model, env, m, num_loc, batch, args)
            r.update(m=m, n=n, num_loc=num_loc, params=params)
            greedy_rows.append(r)
            print(f"# greedy ({m}, {n}) batch {batch}: {r['ms_map']:.2f} ms/map", flush=True)

    print()
    print("| (m, n) | num_loc | AM params | baseline | step = instances x samples | step ms (best / median) "
          "| train solutions/s | train instances/s |")
    print("|---|---:|---:|---|---:|---:|---:|---:|")
    for r in train_rows:
        bl = BASELINE_LABELS[r["baseline"]]
        print(f"| ({r['m']}, {r['n']}) | {r['num_loc']} | {r['params']:,} | {bl} | {r['instances']} x {r['k']} "
              f"| {r['best'] * 1e3:.0f} / {r['median'] * 1e3:.0f} | {r['solutions_s']:.0f} | {r['instances_s']:.0f} |")
    print()
    print("| (m, n) | num_loc | AM params | greedy batch | ms / map (best) | batch ms (best / median) "
          "| mean cost (untrained) |")
    print("|---|---:|---:|---:|---:|---:|---:|")
    for r in greedy_rows:
        print(f"| ({r['m']}, {r['n']}) | {r['num_loc']} | {r['params']:,} | {r['batch']} | {r['ms_map']:.2f} "
              f"| {r['best'] * 1e3:.1f} / {r['median'] * 1e3:.1f} | {r['cost']:.3f} |")
    print()
    print(f"rl4co {rl4co.__version__}, torch {torch.__version__}, {torch.get_num_threads()} threads; "
          f"os.getloadavg() start {tuple(round(x, 2) for x in load0)}, "
          f"end {tuple(round(x, 2) for x in os.getloadavg())}")


if __name__ == "__main__":
    main()
