"""How far a label store's plans are from a policy: its teacher-forced NLL and agreement on them.

For each store, on the shards given (the same indices hold the same maps in
every store of one recipe's ``data`` and ``labels.seed``), the model scores
every label decision given the label's earlier ones (``decoding.score``):

- ``nll``: the mean negative log-likelihood per real decision (area, corner
  and pattern together), in nats; labels with optimal modes get a large one
  from a few mode decisions the network all but rules out, whatever their
  area orders, so ``agree`` is the measure of how far the orders are;
- ``agree``: the share of real decisions where the model's greedy choice in
  the label's state is the label's (area, corner and pattern);
- the labels' mean cost against the model's own greedy plans on the same
  maps (optimal modes, and the network's own: ``greedy``, ``greedy+raw``).

A store of the model's own ``greedy+raw`` plans has agreement 1 (ties aside)::

    python benchmarks/label_distance.py data/labels_pr data/labels_a8raw --shards 46,13,225,162,280,66
"""

from __future__ import annotations

import argparse
import sys

import jax
import jax.numpy as jnp
import numpy as np

from armata_jax import decoding, inference, pipeline
from armata_jax.train import labels


def distance(model: inference.Model, store: str, shards: list[int]) -> dict:
    """``nll``, ``agree`` and ``label_cost`` of ``store``'s ``shards`` under ``model``,
    with ``greedy`` and ``greedy_raw``: the model's greedy costs on the same maps."""
    variables, config = model
    nll = agree = decisions = 0.0
    costs, greedy, raw = [], [], []
    for index in shards:
        maps, plans, cost, _ = labels.read_shard(labels.shard_path(store, index))
        scored = decoding.score(variables, config, maps, plans, agreement=True)
        decisions += float(jnp.sum(maps.num_areas))
        nll -= float(jnp.sum(scored.step_logp))
        agree += float(jnp.sum(scored.step_agree))
        costs.append(cost)
        for method, into in (("greedy", greedy), ("greedy+raw", raw)):
            solved = pipeline.solve(method, maps, model=model, key=jax.random.PRNGKey(0), threads=1)
            into.append(np.asarray(solved.cost))
    mean = lambda xs: float(np.mean(np.concatenate(xs)))
    return {"nll": nll / decisions, "agree": agree / decisions, "label_cost": mean(costs),
            "greedy": mean(greedy), "greedy_raw": mean(raw), "decisions": int(decisions)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("stores", nargs="+", help="label store directories")
    parser.add_argument("--shards", required=True, help="comma-separated shard indices, e.g. 0,5,9")
    parser.add_argument("--model", default=None, help="a saved model directory (default: the shipped model)")
    args = parser.parse_args(argv)
    try:
        shards = [int(s) for s in args.shards.split(",")]
    except ValueError:
        parser.error(f"--shards {args.shards!r}: expected comma-separated integers")
    model = inference.load_model(args.model)
    for store in args.stores:
        d = distance(model, store, shards)
        print(f"{store}: nll {d['nll']:.3f} nats/decision, agree {d['agree']:.3f} over {d['decisions']} decisions; "
              f"labels {d['label_cost']:.3f}, the model's greedy {d['greedy']:.3f} "
              f"({(d['label_cost'] / d['greedy'] - 1) * 100:+.2f}%), greedy+raw {d['greedy_raw']:.3f} "
              f"({(d['label_cost'] / d['greedy_raw'] - 1) * 100:+.2f}%)", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
