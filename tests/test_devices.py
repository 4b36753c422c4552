"""The model's decoders split a batch over the local devices: the same results
as one device, in one program without collectives (tested on 2 host CPU
devices, in a subprocess: the device count is fixed when JAX starts)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import pytest

from armata_jax import parallel, solver, strategies
from armata_jax.nn import ModelConfig

_SCRIPT = """
import json, re, sys
import jax, numpy as np
from armata_jax import generator, pipeline, solver
from armata_jax.nn import ModelConfig, init_params

config = ModelConfig(d=16, layers=1, heads=2, d_corner=16, d_pattern=16, k=4, agents_encoder=False)
maps = generator.generate_batch(jax.random.PRNGKey(3), 3, 9, 5)  # 5 maps: one device's part padded
variables = init_params(jax.random.PRNGKey(0), config, jax.tree.map(lambda x: x[0], maps))
key, out = jax.random.PRNGKey(1), {"devices": jax.local_device_count()}
abstract = lambda tree: jax.tree.map(lambda x: jax.ShapeDtypeStruct(np.shape(x), np.asarray(x).dtype), tree)
for strategy in ("greedy", "augment:8", "starts:3"):
    decoder = pipeline.parse_method(strategy).decoder
    one = solver.make_solver(config, decoder, threads=1, devices=1, route_len=3)(variables, maps, key, 1.0)
    split = solver.make_solver(config, decoder, threads=1, route_len=3)  # with the optimal modes and costs
    two = split(variables, maps, key, 1.0)
    padded = jax.tree.map(lambda x: np.concatenate([x, x[-1:]]), maps)  # 6 maps: 3 per device
    hlo = split.program.lower(*abstract((variables, padded, (key, 1.0)))).compile().as_text()
    out[strategy] = {
        "equal": all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(one), jax.tree.leaves(two))),
        "collectives": sorted(set(re.findall(r"= \\S+ (all-reduce|all-gather|all-to-all|collective-permute)"
                                             r"(?:-start)?\\(", hlo))),
        "devices": [len(x.sharding.device_set) for x in jax.tree.leaves(two)],
    }
# The one solve path (armata solve, evaluate.py) on both devices, against one device's decode.
solved = pipeline.solve("greedy+raw", maps, model=(variables, config), threads=1)
one = solver.make_solver(config, pipeline.parse_method("greedy").decoder, threads=1, devices=1)(
    variables, maps, key, 1.0)[0]
out["pipeline_equal"] = all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(one),
                                                                  jax.tree.leaves(solved.solution)))
print(json.dumps(out))
"""


@pytest.mark.slow
def test_two_host_devices_solve_as_one():
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2".strip()
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    root = str(Path(__file__).resolve().parents[1])
    done = subprocess.run([sys.executable, "-c", _SCRIPT], capture_output=True, text=True, env=env, cwd=root)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["devices"] == 2
    for strategy in ("greedy", "augment:8", "starts:3"):
        assert out[strategy]["equal"], strategy
        assert out[strategy]["collectives"] == [], strategy  # each device solves its part alone
        assert set(out[strategy]["devices"]) == {1}, strategy  # the results come back on one device
    assert out["pipeline_equal"]


def test_samplers_are_not_split_over_devices():
    # A sampler's draws depend on the batch's shape: it stays one jitted program.
    config = ModelConfig(d=16, layers=1, heads=2, d_corner=16, d_pattern=16, k=4, agents_encoder=False)
    assert hasattr(solver.make_solver(config, strategies.Sample(4), threads=1), "lower")


def test_device_count_is_checked():
    assert parallel.check_devices(None) == len(jax.local_devices())
    with pytest.raises(ValueError, match="devices"):
        parallel.check_devices(0)
    with pytest.raises(ValueError, match="local device"):
        parallel.check_devices(len(jax.local_devices()) + 1)
