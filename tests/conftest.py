import os
from pathlib import Path

import jax
import numpy as np
import pytest

# The suite compiles with XLA's quick settings (no LLVM optimisation, no CPU
# fusion emitters): the same programs, the same results up to float rounding,
# compiled 2-3x faster. A search can then break an exact tie the other way (an
# exact solver's equally good route, a local-search path), which the one test
# that pins plans bit for bit, test_behaviour_reference.py, allows for under
# these settings only. Must run before JAX starts a backend, which reads
# XLA_FLAGS once; subprocesses inherit it. ARMATA_QUICK_XLA=0 runs the whole
# suite with the shipped settings instead.
QUICK_XLA_FLAGS = "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false"
if os.environ.get("ARMATA_QUICK_XLA", "1") != "0" and QUICK_XLA_FLAGS not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {QUICK_XLA_FLAGS}".strip()

# Most of the suite's time is XLA compilation, and many tests compile the same
# programs (a resumed run, a second process, the next run of the suite): keep a
# persistent compilation cache in the repository (.cache/jax-tests/, ignored by
# git; delete it to start cold), or wherever JAX_COMPILATION_CACHE_DIR points
# (empty: no cache). Every program is cached, however quick to compile, so that
# a warm run recompiles next to nothing. Subprocesses inherit both settings
# through the environment.
_ROOT = Path(__file__).resolve().parents[1]
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_ROOT / ".cache" / "jax-tests"))
_CACHE = os.environ["JAX_COMPILATION_CACHE_DIR"]
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
if _CACHE:
    Path(_CACHE).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", _CACHE)
    jax.config.update("jax_persistent_cache_min_compile_time_secs",
                      float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))

from armata_jax import generator, problem
from tests.crash_rerun import pytest_sessionfinish  # noqa: F401  (a hook: re-runs a test whose worker crashed)


@pytest.fixture(scope="session")
def make_batch():
    """``make_batch(m, n, count, seed, return_to_start=True)`` -> generated batch (cached)."""
    cache = {}

    def make(m, n, count=8, seed=0, return_to_start=True):
        k = (m, n, count, seed, return_to_start)
        if k not in cache:
            cache[k] = generator.generate_batch(
                jax.random.PRNGKey(seed), m, n, count, return_to_start=return_to_start
            )
        return cache[k]

    return make


@pytest.fixture(scope="session")
def sample_batch():
    """``sample_batch(key, data, batch_size, bucket=None)``: ``train.data.sample_batch``
    jitted, compiled once per (data section, batch size, bucket), as the training
    program runs it. Eagerly every call compiles the generator's loops again
    (seconds a call)."""
    from armata_jax.train import data as data_lib

    compiled = {}

    def sample(key, data, batch_size, bucket=None):
        which = None if bucket is None else (bucket.sizes.tobytes(), bucket.probs.tobytes())
        if (data, batch_size, which) not in compiled:
            compiled[data, batch_size, which] = jax.jit(
                lambda k: data_lib.sample_batch(k, data, batch_size, bucket))
        return compiled[data, batch_size, which](key)

    return sample


def take(tree, i):
    """Element ``i`` of a batched pytree."""
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def random_batch(seed: int, m: int, n: int, count: int) -> problem.Instance:
    """Random maps (overlaps allowed: the model and the rules do not care).
    Sides 0.02..0.06 with swath 0.01 give both odd and even lane counts."""
    rng = np.random.default_rng(seed)
    half = rng.uniform(0.01, 0.03, (count, n))
    centers = rng.uniform(0.05, 0.95, (count, n, 2))
    agents = rng.uniform(0.0, 1.0, (count, m, 2))
    return problem.make_instance(agents, centers, half)


def assert_valid_solution(solution, m, n):
    """Every area once, round-robin agents, corners and patterns in range."""
    area = np.asarray(solution.area)[..., :n]
    agent = np.asarray(solution.agent)[..., :n]
    assert np.all(np.sort(area, axis=-1) == np.arange(n))
    assert np.all(agent == np.arange(n) % m)
    assert np.all((np.asarray(solution.corner)[..., :n] >= 0) & (np.asarray(solution.corner)[..., :n] < 4))
    assert np.all((np.asarray(solution.pattern)[..., :n] >= 0) & (np.asarray(solution.pattern)[..., :n] < 2))


# The heaviest files first, by their time in a cold one-process run (seconds:
# 95, 82, 56, 48, 32, 29, 25, 25, 24, 23): xdist hands out whole files
# (--dist loadfile), so a heavy one started last would leave the other worker
# idle while it runs. pyproject.toml passes --no-loadscope-reorder, or xdist
# would re-sort the files by their number of tests. Other files keep their order.
_HEAVY_FIRST = ("test_train.py", "test_decode_reference.py", "test_decoding.py", "test_self_improve.py",
                "test_evaluate.py", "test_refine.py", "test_user_paths.py", "test_baselines.py",
                "test_model.py", "test_behaviour_reference.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(_HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))
