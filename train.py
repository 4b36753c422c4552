"""Train an ARMATA model: ``python train.py --config configs/<name>.yaml [--set key=value ...]``.

See ``armata_jax.train.loop.train`` for what a run directory holds.
"""

from __future__ import annotations

import argparse
import sys

from armata_jax.train import config as config_lib
from armata_jax.train.labels import StoreError
from armata_jax.train.loop import TrainingDiverged, train


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="YAML config (configs/paper.yaml, cpu.yaml, smoke.yaml)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key, e.g. --set train.epochs=5 (repeatable)")
    parser.add_argument("--run-dir", default=None, help="output directory (default runs/<config name>)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its last checkpoint")
    parser.add_argument("--labels-only", action="store_true",
                        help="make (or finish) the config's label store in labels.dir, then stop")
    args = parser.parse_args(argv)
    try:
        cfg = config_lib.load(args.config, args.set)
    except config_lib.ConfigError as err:
        print(f"train.py: error: {err}", file=sys.stderr)
        return 2
    from pathlib import Path

    if args.labels_only:
        from armata_jax.train import labels

        try:
            manifest = labels.make_store(cfg)
        except (labels.StoreError, RuntimeError) as err:
            print(f"train.py: error: {err}", file=sys.stderr)
            return 1
        print(f"{cfg.labels.dir}: {len(manifest['shards'])} shards, {manifest['maps']} maps, "
              f"mean cost {manifest['mean_cost']:.4f}, {manifest['teacher_core_seconds'] / 3600:.2f} "
              "teacher core-hours")
        return 0
    run_dir = args.run_dir or str(Path("runs") / Path(args.config).stem)
    try:
        train(cfg, run_dir, resume=args.resume)
    except (TrainingDiverged, FileExistsError, FileNotFoundError, config_lib.ConfigError, StoreError) as err:
        print(f"train.py: error: {err}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
