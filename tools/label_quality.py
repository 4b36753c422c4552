"""How good a label store's teacher is: its labels against another store's on the same maps.

Two stores made with the same ``data`` section and ``labels.seed`` hold the
same maps in their shards of equal index, whatever their teachers, so the
shards they share compare the teachers map by map. Make a checking slice with
PyVRP, then compare::

    python train.py --config configs/supervised.yaml --labels-only \\
        --set labels.teacher=pyvrp:2 --set labels.dir=data/labels_pyvrp --set labels.shards=4
    python tools/label_quality.py data/labels data/labels_pyvrp

Prints, per shard and over all, the mean cost of each and the first's mean
gap to the second (with a 95% interval over the maps), and each store's size
and teacher core-hours from its manifest.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from armata_jax.train import labels


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("store", help="the store whose teacher is checked")
    parser.add_argument("reference", help="a store of the same maps (e.g. PyVRP's labels)")
    args = parser.parse_args(argv)
    for store in (args.store, args.reference):
        manifest = json.loads((Path(store) / labels.MANIFEST_FILE).read_text())
        print(f"{store}: teacher {manifest['labels']['teacher']}, {len(manifest['shards'])} shards, "
              f"{manifest['maps']} maps, {manifest['teacher_core_seconds'] / 3600:.3f} teacher core-hours")
    a, b = json.loads((Path(args.store) / labels.STORE_FILE).read_text()), \
        json.loads((Path(args.reference) / labels.STORE_FILE).read_text())
    if a["data"] != b["data"] or a["labels"]["seed"] != b["labels"]["seed"]:
        print("error: the stores hold different maps (other data section or labels.seed)", file=sys.stderr)
        return 2
    common = sorted(set(labels.shard_indices(args.store)) & set(labels.shard_indices(args.reference)))
    if not common:
        print("error: the stores share no shard", file=sys.stderr)
        return 2
    print("| shard | (m, n) | store | reference | gap % |\n|---|---|---:|---:|---:|")
    gaps = []
    for i in common:
        maps_a, _, cost_a, rec = labels.read_shard(labels.shard_path(args.store, i))
        maps_b, _, cost_b, _ = labels.read_shard(labels.shard_path(args.reference, i))
        if not np.array_equal(np.asarray(maps_a.centers), np.asarray(maps_b.centers)):
            print(f"error: shard {i} holds different maps in the two stores", file=sys.stderr)
            return 2
        gap = 100.0 * (cost_a.astype(np.float64) / cost_b - 1.0)
        gaps.append(gap)
        print(f"| {i} | ({rec['num_agents']}, {rec['num_areas']}) | {cost_a.mean():.4f} | {cost_b.mean():.4f} "
              f"| {gap.mean():+.2f} |")
    gaps = np.concatenate(gaps)
    half = 1.96 * gaps.std(ddof=1) / np.sqrt(gaps.size) if gaps.size > 1 else float("nan")
    print(f"\nover {gaps.size} maps: the store's labels are {gaps.mean():+.2f}% ± {half:.2f}% (95%) "
          "against the reference's")
    return 0


if __name__ == "__main__":
    sys.exit(main())
