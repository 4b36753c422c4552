"""Branch a training run: a new run directory that continues RUN_DIR's latest
checkpoint (parameters, optimiser state, epoch) under a changed config.

    python benchmarks/branch_run.py RUN_DIR NEW_DIR --set expert.every=10 [--set ...]
    python train.py --config NEW_DIR/config.yaml --run-dir NEW_DIR --resume

Two branches of one checkpoint, resumed side by side on their own cores,
compare a change (expert iteration, another loss) from the same state at
equal time. NEW_DIR gets the latest checkpoint, RUN_DIR's metrics up to it
(so that time and validation curves continue) and its best model. An
override that changes the optimiser state's structure (``optim.schedule``,
``optim.mode_lr_scale``) makes the resume fail: start such a stage with
``train.init_from`` instead.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from armata_jax.train import config as config_lib  # noqa: E402


def branch(run_dir: Path, new_dir: Path, overrides: list[str]) -> int:
    """Make ``new_dir``; returns the epoch it continues from."""
    steps = [int(p.name) for p in (run_dir / "checkpoints").iterdir() if p.name.isdigit()]
    if not steps:
        raise SystemExit(f"{run_dir / 'checkpoints'} holds no checkpoint")
    if new_dir.exists():
        raise SystemExit(f"{new_dir} exists; pick a new directory")
    latest = max(steps)
    config = config_lib.load(run_dir / "config.yaml", overrides)
    new_dir.mkdir(parents=True)
    shutil.copytree(run_dir / "checkpoints" / str(latest), new_dir / "checkpoints" / str(latest))
    rows = (run_dir / "metrics.jsonl").read_text().splitlines()
    kept = [r for r in rows if r.strip() and json.loads(r)["epoch"] <= latest]
    (new_dir / "metrics.jsonl").write_text("".join(r + "\n" for r in kept))
    if (run_dir / "best_model").is_dir():
        shutil.copytree(run_dir / "best_model", new_dir / "best_model")
    config_lib.save(config, new_dir / "config.yaml")
    return latest


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("new_dir", type=Path)
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = parser.parse_args()
    epoch = branch(args.run_dir, args.new_dir, args.set)
    print(f"{args.new_dir}: continues {args.run_dir} from epoch {epoch}")


if __name__ == "__main__":
    main()
