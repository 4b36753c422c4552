#!/usr/bin/env bash
# Peer benchmark: rl4co's Attention Model on rl4co's mTSP env, in its own venv.
#
#   bash benchmarks/peer_rl4co.sh [--sizes 5x40,8x72] [--repeats 3] [...]
#
# Creates (or reuses) .peer_venv/ in the repository root with the exact versions
# below (CPU torch; rl4co is never a dependency of armata-jax), then runs
# benchmarks/peer_rl4co.py with that venv's python; all arguments are passed on
# (see the docstring of peer_rl4co.py). PYTHON=python3.11 picks the interpreter
# that makes the venv (Python >= 3.10).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.peer_venv"
PY="${PYTHON:-python3}"

# Found working together on CPU (Python 3.11): torch 2.13.0+cpu with rl4co 0.7.0.
TORCH_PIN="torch==2.13.0"
PINS=(
  "$TORCH_PIN"
  rl4co==0.7.0
  tensordict==0.15.7
  torchrl==0.15.0
  hoptorch==0.1.4
  pyvers==0.2.3
  lightning==2.6.6
  pytorch-lightning==2.6.6
  lightning-utilities==0.15.3
  torchmetrics==1.9.0
  numpy==2.4.6
  scipy==1.17.1
  einops==0.8.2
  hydra-core==1.3.8
  hydra-colorlog==1.2.0
  omegaconf==2.3.1
  pyrootutils==1.0.4
  rich==15.0.0
  robust-downloader==0.0.2
  matplotlib==3.11.2
  wandb==0.31.0
)
STAMP="$VENV/.peer_rl4co_pins"

if [ ! -x "$VENV/bin/python" ]; then
  echo "# creating $VENV" >&2
  "$PY" -m venv "$VENV"
fi

if [ ! -f "$STAMP" ] || [ "$(cat "$STAMP")" != "${PINS[*]}" ]; then
  echo "# installing into $VENV: ${PINS[*]}" >&2
  PIP=("$VENV/bin/python" -m pip --disable-pip-version-check -q)
  # torch first and alone (the CPU build), then everything else with torch pinned in
  # the same resolve, so that nothing can replace it with another (e.g. CUDA) build.
  "${PIP[@]}" install "$TORCH_PIN"
  "${PIP[@]}" install "${PINS[@]}"
  "$VENV/bin/python" - <<'EOF'
import torch, rl4co
assert torch.__version__.split("+")[0] == "2.13.0", torch.__version__
print(f"# venv ready: torch {torch.__version__} (CUDA build: {torch.version.cuda}), rl4co {rl4co.__version__}",
      flush=True)
EOF
  printf '%s' "${PINS[*]}" > "$STAMP"
fi

exec "$VENV/bin/python" "$ROOT/benchmarks/peer_rl4co.py" "$@"
