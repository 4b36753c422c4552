"""Branch a training run: a new run directory that continues RUN_DIR's latest
checkpoint (parameters, optimiser state, epoch) under a changed config.

    python tools/branch_run.py RUN_DIR NEW_DIR --set expert.every=10 [--set ...]
    python train.py --config NEW_DIR/config.yaml --run-dir NEW_DIR --resume

Two branches of one checkpoint, resumed side by side on their own cores,
compare a change (expert iteration, another loss) from the same state at
equal time. NEW_DIR gets the latest checkpoint, RUN_DIR's metrics up to it
(so that time and validation curves continue) and its best model
(``armata_jax.train.loop.branch``). An override that changes the optimiser
state's structure (``optim.schedule``, ``optim.mode_lr_scale``) makes the
resume fail: start such a stage with ``train.init_from`` instead.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from armata_jax.train import loop  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("new_dir", type=Path)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args(argv)
    epoch = loop.branch(args.run_dir, args.new_dir, args.set)
    print(f"{args.new_dir}: continues {args.run_dir} from epoch {epoch}")


if __name__ == "__main__":
    main()
