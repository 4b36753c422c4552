"""The fast decode step against the code it replaced.

``tests/data/decode_reference.npz`` holds the decisions, per-step
log-probabilities, entropies, costs and (train mode) gradients that the
unfolded decoder of commit faadf50 produced (``tests/make_decode_reference.py``
wrote it). The current code must make the same decisions and give the same
log-probabilities to ``2e-5 (1 + |logp|)``: greedy, sampled with the same
Gumbel noise, and teacher-forced, by the sequential scan and by the parallel
scorer, in eval and train mode, for the stage-2 model (mode_context, no agents
encoder) and a small model with the paper's agents encoder.
"""

from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax.traverse_util import flatten_dict, unflatten_dict

from armata_jax import decoding, inference
from armata_jax.nn import init_params
from tests import make_decode_reference as ref_maker

PATH = os.path.join(os.path.dirname(__file__), "data", "decode_reference.npz")
# The fresh paper-size model's variables, init_params(PRNGKey(0), PAPER_SMALL,
# maps["m8_n72"]) as the shipped XLA settings compute them (the recording's).
# The suite's quick settings (conftest.py) round the init differently in the
# last bit, and one bias gradient of the agents encoder, a sum of terms that
# nearly cancel, then moves by 10% (relative L2): the gradients are checked at
# these exact values, and the init against them to float32 rounding.
PAPER_INIT = os.path.join(os.path.dirname(__file__), "data", "decode_reference_paper_init.npz")

# The test programs compile without LLVM optimisation and fusion emitters
# (XLA:CPU): several times faster to compile, the same decisions, and
# log-probabilities and gradients well within the tolerances below.
FAST_COMPILE = (
    {"xla_backend_optimization_level": 0, "xla_cpu_use_fusion_emitters": False}
    if jax.default_backend() == "cpu" else {}
)
fast_jit = functools.partial(jax.jit, compiler_options=FAST_COMPILE)


@pytest.fixture(scope="module")
def ref():
    return np.load(PATH)


MAP_FIELDS = ("agents", "centers", "half_sizes", "return_to_start", "area_mask", "agent_mask")


@functools.lru_cache(maxsize=None)
def models():
    shipped, shipped_config = inference.load_model(ref_maker.STAGE2_MODEL)
    # The recorded maps themselves: the suite's quick XLA settings (conftest.py)
    # generate them to within float32 rounding, not bit for bit, and a map one
    # ulp off could flip a near-tie of the decoder.
    with np.load(PATH) as ref:
        maps = {name: inst.replace(**{f: jnp.asarray(ref[f"maps/{name}/{f}"]) for f in MAP_FIELDS})
                for name, inst in ref_maker.maps().items()}
    paper = unflatten_dict(dict(np.load(PAPER_INIT)), sep="/")
    return {"shipped": (shipped, shipped_config), "paper": (paper, ref_maker.PAPER_SMALL)}, maps


def close_logp(got, want):
    # 2e-5: float32 rounding differs between CPUs (train mode, batch norm over
    # the batch, was 1.04e-5 from the recording on an AVX2 AMD EPYC).
    got, want = np.asarray(got), np.asarray(want)
    err = np.abs(got - want) / (1.0 + np.abs(want))
    assert err.max() <= 2e-5, f"log-probabilities differ by up to {err.max():.2e} (relative)"


def test_maps_are_the_recorded_ones(ref):
    # The generator still makes the recorded maps (to float32 rounding; bit for
    # bit under the shipped XLA settings, which test_behaviour_reference pins).
    for name, instances in ref_maker.maps().items():
        for field in MAP_FIELDS:
            got, want = np.asarray(getattr(instances, field)), ref[f"maps/{name}/{field}"]
            if np.issubdtype(want.dtype, np.floating):
                np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
            else:
                np.testing.assert_array_equal(got, want)


def test_paper_init_is_the_stored_one():
    got = flatten_dict(init_params(jax.random.PRNGKey(0), ref_maker.PAPER_SMALL, ref_maker.maps()["m8_n72"]), sep="/")
    with np.load(PAPER_INIT) as want:
        assert set(got) == set(want.files)
        for name, value in got.items():
            np.testing.assert_allclose(value, want[name], rtol=1e-6, atol=1e-6, err_msg=name)


def test_parameter_tree_is_the_old_one(ref):
    """The folded networks keep the parameters' names (a gradient per parameter
    was recorded), so saved models load; their fresh values are checked through
    the paper model's decisions below, which depend on all of them."""
    variables = models()[0]["paper"][0]
    recorded = {k.split("/grad/", 1)[1] for k in ref.files if k.startswith("paper/m8_n72/train/sample/grad/")}
    assert recorded == set(flatten_dict(variables["params"], sep="/"))


@functools.lru_cache(maxsize=None)
def decoded(model: str, maps: str, train: bool):
    """``(forced solution, {greedy, sample, forced, scored: RolloutResult})`` of
    ``model`` on ``maps``, one compiled program (cached: the gradient test
    differentiates at the sampled solution)."""
    all_models, all_maps = models()
    variables, config = all_models[model]
    instances = all_maps[maps]
    forced = ref_maker.forced_solution(instances, 11)

    @fast_jit
    def run(v):
        return {
            "greedy": decoding.rollout(v, config, instances, greedy=True, train=train),
            "sample": decoding.rollout(v, config, instances, jax.random.PRNGKey(3), train=train),
            "forced": decoding.rollout(v, config, instances, actions=forced, train=train),
            "scored": decoding.score(v, config, instances, forced, train=train),
        }

    return forced, run(variables)


@pytest.mark.parametrize("model", ["shipped", "paper"])
@pytest.mark.parametrize("maps", ["m8_n72", "padded"])
@pytest.mark.parametrize("train", [False, True], ids=["eval", "train"])
def test_decisions_and_log_probabilities_match_the_unfolded_decoder(ref, model, maps, train):
    base = f"{model}/{maps}/{'train' if train else 'eval'}"
    forced, results = decoded(model, maps, train)
    np.testing.assert_array_equal(forced.area, ref[f"{model}/{maps}/forced_area"])

    for name, res in results.items():
        want = f"{base}/{'forced' if name == 'scored' else name}"
        for field in ("area", "corner", "pattern"):
            np.testing.assert_array_equal(getattr(res.solution, field), ref[f"{want}/{field}"], err_msg=name)
        close_logp(res.step_logp, ref[f"{want}/step_logp"])
        np.testing.assert_allclose(res.step_entropy, ref[f"{want}/step_entropy"], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(res.cost, ref[f"{want}/cost"], rtol=1e-6, atol=1e-5)


@pytest.mark.parametrize("model", ["shipped", "paper"])
def test_training_gradient_matches_backprop_through_the_sampling_scan(ref, model):
    """The gradient of the summed log-probabilities of the sampled and of the
    forced solutions (train mode), now from the parallel scorer, equals the old
    gradient through the decode scan."""
    all_models, all_maps = models()
    variables, config = all_models[model]
    instances = all_maps["m8_n72"]
    base = f"{model}/m8_n72/train"
    # The train-mode sampling rollout (checked against the reference above).
    forced, results = decoded(model, "m8_n72", True)

    def total(params, solutions):
        v = {"params": params, "batch_stats": variables["batch_stats"]}
        return decoding.score(v, config, instances, solutions, train=True).logp.sum()

    grad = fast_jit(jax.grad(total))  # one program for both solutions
    for name, solutions in (("sample", results["sample"].solution), ("forced", forced)):
        # As host arrays, so that both have one input type (a rollout's output
        # carries the loaded model's sharding), which compiles once.
        solutions = jax.tree_util.tree_map(np.asarray, solutions)
        grads = flatten_dict(grad(variables["params"], solutions), sep="/")
        for path, g in grads.items():
            want = ref[f"{base}/{name}/grad/{path}"]
            if path.endswith("W_1/bias"):
                # b_1 . q cancels in Networks II/III's softmax: the old gradient
                # is rounding noise, the folded networks' exactly 0.
                assert not np.asarray(g).any()
                kernel = ref[f"{base}/{name}/grad/{path[:-4]}kernel"]
                assert np.linalg.norm(want) < 1e-3 * np.linalg.norm(kernel)
                continue
            # Relative L2 error per parameter: a ReLU input within rounding of 0
            # can flip and move a single entry more than rounding does.
            err = np.linalg.norm(np.asarray(g) - want) / (np.linalg.norm(want) + 1e-6)
            assert err < 2e-3, f"{name} {path}: relative error {err:.1e}"
