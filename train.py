"""Train an ARMATA model: ``python train.py --config configs/<name>.yaml [--set key=value ...]``.

See ``armata_jax.train.loop.train`` for what a run directory holds. On several
hosts every process runs the same command with ``--coordinator HOST:PORT
--num-processes N --process-id I`` (or ``--distributed`` where JAX detects the
cluster), and the run directory must be on a file system they share.
"""

from __future__ import annotations

import argparse
import os
import re
import sys

from armata_jax.train import config as config_lib
from armata_jax.train.labels import StoreError
from armata_jax.train.loop import TrainingDiverged, train


def distributed_options(args: argparse.Namespace) -> dict | None:
    """``jax.distributed.initialize``'s arguments from the flags, or None for one
    process; a ``ValueError`` names a bad or missing flag."""
    explicit = {"--coordinator": args.coordinator, "--num-processes": args.num_processes,
                "--process-id": args.process_id}
    given = [name for name, value in explicit.items() if value is not None]
    if args.heartbeat_timeout < 1:
        raise ValueError(f"--heartbeat-timeout must be at least 1 second, got {args.heartbeat_timeout}")
    if not given:
        return {"heartbeat_timeout_seconds": args.heartbeat_timeout} if args.distributed else None
    missing = [name for name in explicit if name not in given]
    if missing:
        raise ValueError(f"{', '.join(given)} needs {' and '.join(missing)} as well "
                         "(or --distributed alone, to join a cluster JAX detects)")
    host, _, port = args.coordinator.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ValueError(f"--coordinator must be HOST:PORT, got {args.coordinator!r}")
    if args.num_processes < 1:
        raise ValueError(f"--num-processes must be at least 1, got {args.num_processes}")
    if not 0 <= args.process_id < args.num_processes:
        raise ValueError(f"--process-id must be in 0..{args.num_processes - 1} for --num-processes "
                         f"{args.num_processes}, got {args.process_id}")
    return {"coordinator_address": args.coordinator, "num_processes": args.num_processes,
            "process_id": args.process_id, "heartbeat_timeout_seconds": args.heartbeat_timeout}


def start_distributed(options: dict) -> None:
    """Join the other processes (before anything starts a JAX backend)."""
    import jax

    # Collectives between the CPU devices of different processes (none by
    # default); an accelerator's own backend ignores this.
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(**options)


def cpu_thread_headroom(environ=os.environ) -> None:
    """Two XLA:CPU worker threads per CPU device of this process (``PJRT_NPROC``,
    unless it is set); call before JAX starts its CPU backend."""
    # XLA:CPU lets a collective start once the loop before it in the schedule has
    # been launched, not finished, and a device waiting in a rendezvous holds its
    # worker thread. The decision loop of every training batch holds collectives
    # (batch norm over the sharded batch): with one worker per device (the
    # default on 2 cores with 2 devices) one device can wait in a collective after
    # the loop while the other waits inside it, and neither has a thread to go on.
    found = re.search(r"xla_force_host_platform_device_count=(\d+)", environ.get("XLA_FLAGS", ""))
    devices = int(found.group(1)) if found else 1
    environ.setdefault("PJRT_NPROC", str(max(len(os.sched_getaffinity(0)), 2 * devices)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", required=True, help="YAML config (configs/paper.yaml, cpu.yaml, smoke.yaml)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key, e.g. --set train.epochs=5 (repeatable)")
    parser.add_argument("--run-dir", default=None, help="output directory (default runs/<config name>)")
    parser.add_argument("--resume", action="store_true", help="continue the run in --run-dir from its last checkpoint")
    parser.add_argument("--labels-only", action="store_true",
                        help="make (or finish) the config's label store in labels.dir, then stop")
    parser.add_argument("--labels-pack", metavar="PATH",
                        help="write the config's label store's plans (not its maps) to PATH (a .npz file, or "
                             "a directory of files of 256 shards each, unchanged ones left as they are), then stop")
    parser.add_argument("--labels-unpack", metavar="PATH",
                        help="add the shards packed in PATH (a file or such a directory) to the config's label "
                             "store, maps made again from the recipe, then stop; with --labels-only, then make the rest")
    parser.add_argument("--labels-merge", metavar="STORE", nargs="+",
                        help="write into the config's label store every shard of these stores of its maps, "
                             "each map's cheapest label kept, then stop")
    group = parser.add_argument_group("several processes (one per host, all with the same command)")
    group.add_argument("--coordinator", metavar="HOST:PORT", help="process 0's address, which every process reaches")
    group.add_argument("--num-processes", type=int, metavar="N", help="how many processes train together")
    group.add_argument("--process-id", type=int, metavar="I", help="this process's index, 0 to N - 1")
    group.add_argument("--distributed", action="store_true",
                       help="join the cluster JAX detects (Slurm, Open MPI, a TPU pod) without the three flags")
    group.add_argument("--heartbeat-timeout", type=int, default=100, metavar="S",
                       help="seconds after which a silent process counts as dead and every process stops (default 100)")
    args = parser.parse_args(argv)
    try:
        distributed = distributed_options(args)
    except ValueError as err:
        print(f"train.py: error: {err}", file=sys.stderr)
        return 2
    try:
        cfg = config_lib.load(args.config, args.set)
    except config_lib.ConfigError as err:
        print(f"train.py: error: {err}", file=sys.stderr)
        return 2
    from pathlib import Path

    labels_job = args.labels_only or args.labels_pack or args.labels_unpack or args.labels_merge
    if distributed is not None and labels_job:
        print("train.py: error: --labels-only, --labels-pack, --labels-unpack and --labels-merge run on one process "
              "(labels.workers spreads a store over cores)", file=sys.stderr)
        return 2
    if distributed is not None and cfg.train.algorithm == "supervised":
        print("train.py: error: train.algorithm=supervised trains on one process (its label feed is read by "
              "one host); start it without --coordinator/--distributed", file=sys.stderr)
        return 2
    if not labels_job:  # the label store's workers size their own threads
        cpu_thread_headroom()
    if distributed is not None:
        start_distributed(distributed)
    if args.labels_pack or args.labels_unpack or args.labels_merge:
        from armata_jax.train import labels

        try:
            if args.labels_merge:
                merged = labels.merge_stores(cfg, args.labels_merge)
                print(f"{cfg.labels.dir}: {len(merged['shards'])} shards, {merged['maps']} maps, "
                      f"mean cost {merged['mean_cost']:.4f}")
            if args.labels_pack:
                packed = labels.pack_store(cfg.labels.dir, args.labels_pack)
                print(f"{args.labels_pack}: {packed['shards']} shards, {packed['maps']} maps, "
                      f"{packed['bytes'] / 2**20:.1f} MiB, {len(packed['written'])} file(s) written")
            if args.labels_unpack:
                labels.unpack_store(cfg, args.labels_unpack)
        except labels.StoreError as err:
            print(f"train.py: error: {err}", file=sys.stderr)
            return 1
        if not args.labels_only:
            return 0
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
        return _stop(distributed, 1)
    except BaseException as err:
        if distributed is None:
            raise
        import jax

        if isinstance(err, jax.errors.JaxRuntimeError):  # a collective with a process that is gone
            first = str(err).strip().splitlines()[0]
            print(f"train.py: error: a process of this run stopped ({first}); its last whole checkpoint "
                  f"is in {Path(run_dir) / 'checkpoints'}: run all processes again with --resume",
                  file=sys.stderr)
            return _stop(distributed, 1)
        import traceback

        traceback.print_exc()
        return _stop(distributed, 1)
    return 0


def _stop(distributed: dict | None, code: int) -> int:
    """``code``, or on several processes an immediate exit with it: the others
    wait in a collective, and only this process's end tells them to stop (their
    runtime then ends them within the heartbeat timeout)."""
    if distributed is None:
        return code
    sys.stderr.flush()
    sys.stdout.flush()
    os._exit(code)


if __name__ == "__main__":
    sys.exit(main())
