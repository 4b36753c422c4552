"""Does imitating the policy's own solutions keep its greedy cost? A probe.

    python benchmarks/probe_self_imitation.py --steps 20 [--samples 1 --temperature 50] [--eval-bn]

From the shipped model (with ``model.dynamic_features`` added at zero), run
``--steps`` self-improvement updates (``train.algorithm: self_improve``, the
cpu_wide sizes' optimiser at a constant ``--lr``) on fresh (8, 72) batches of
32 maps, and print the greedy cost on 128 held-out (8, 72) maps every 10
steps, with the cross-entropy and the label cost. With ``--samples 1
--temperature 50`` the one sample is useless, so every label is the policy's
own greedy solution: a perfect self-distillation target. ``--eval-bn`` scores
the labels with batch norm in eval mode (running averages) instead of the
batch's statistics, to rule batch norm out. ``--candidates`` only prints how
the best of ``--samples`` samples at ``--temperature`` compares with greedy on
the held-out maps (the labels' quality), and trains nothing.
"""

from __future__ import annotations

import argparse
from unittest import mock

import jax

from armata_jax import decoding, generator
from armata_jax.train import algorithms, config as config_lib, loop


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--samples", type=int, default=1)
    ap.add_argument("--temperature", type=float, default=50.0)
    ap.add_argument("--lr", type=float, default=5e-5)
    ap.add_argument("--eval-bn", action="store_true")
    ap.add_argument("--algorithm", default="self_improve", choices=["self_improve", "reinforce"])
    ap.add_argument("--candidates", action="store_true")
    args = ap.parse_args()
    cfg = config_lib.load("configs/cpu_wide.yaml", [
        "model.dynamic_features=true", "train.init_from=tests/data/models/armata_cpu",
        f"train.algorithm={args.algorithm}", f"optim.learning_rate={args.lr}", "optim.schedule=constant",
        f"self_improve.num_samples={args.samples}", f"self_improve.temperature={args.temperature}"])
    opt = algorithms.make_optimizer(cfg)
    ts = loop.init_train_state(cfg, opt)
    val = generator.generate_batch(jax.random.PRNGKey(99), 8, 72, 128)
    greedy = jax.jit(lambda v: decoding.greedy(v, cfg.model, val).cost.mean())
    if args.candidates:
        g = decoding.greedy(ts.variables, cfg.model, val).cost
        s = decoding.sample(ts.variables, cfg.model, val, jax.random.PRNGKey(3), args.temperature,
                            args.samples).cost.reshape(-1, args.samples)
        best = s.min(axis=1)
        better = best < g - 1e-4
        print(f"greedy {float(g.mean()):.3f}, samples at T = {args.temperature} {float(s.mean()):.3f}, "
              f"best of {args.samples} {float(best.mean()):.3f}: better than greedy on "
              f"{100 * float(better.mean()):.0f}% of maps, by {float(((g - best) * better).sum() / better.sum()):.3f} there")
        return
    print(f"step 0: held-out greedy {float(greedy(ts.variables)):.3f}", flush=True)
    fn = algorithms.self_improve_step if args.algorithm == "self_improve" else algorithms.reinforce_step
    score = decoding.score
    if args.eval_bn:  # the labels' cross-entropy with running averages, not batch statistics
        patch = mock.patch.object(decoding, "score", lambda *a, train=True, **k: score(*a, train=False, **k))
    else:
        patch = mock.patch.object(decoding, "score", score)
    with patch:
        step = jax.jit(lambda ts, i, k: fn(cfg, cfg.model, opt, ts, i, k))
        for s in range(args.steps):
            batch = generator.generate_batch(jax.random.PRNGKey(1000 + s), 8, 72, 32)
            ts, m, _ = step(ts, batch, jax.random.PRNGKey(s))
            if (s + 1) % 10 == 0:
                extra = (f", cross-entropy {float(m['cross_entropy']):.1f}, label cost {float(m['label_cost']):.3f}"
                         if "cross_entropy" in m else "")
                print(f"step {s + 1}: held-out greedy {float(greedy(ts.variables)):.3f}, "
                      f"entropy {float(m['entropy']):.1f}{extra}", flush=True)


if __name__ == "__main__":
    main()
