#!/usr/bin/env bash
# The decode-step figures of bench_speed.py for an earlier commit and for this
# checkout, measured in the same window (alternating, so a change in the
# machine's speed shows in both columns).
#
#   bash benchmarks/compare_speed.sh [REF] [ROUNDS] [bench_speed.py options...]
#
# REF (default HEAD~1) is checked out with `git worktree` in a temporary folder
# and imported from there (the benchmark script itself is this checkout's).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
REF="${1:-HEAD~1}"
ROUNDS="${2:-2}"
shift $(( $# > 2 ? 2 : $# ))
BASE="$(mktemp -d)/base"
git -C "$ROOT" worktree add --detach -q "$BASE" "$REF"
trap 'git -C "$ROOT" worktree remove --force "$BASE"' EXIT
for round in $(seq "$ROUNDS"); do
  echo "## round $round: $REF ($(git -C "$BASE" rev-parse --short HEAD))"
  PYTHONPATH="$BASE" python "$ROOT/benchmarks/bench_speed.py" "$@" 2>&1 | grep -v -i warning
  echo "## round $round: this checkout ($(git -C "$ROOT" rev-parse --short HEAD)$(git -C "$ROOT" diff --quiet || echo '+changes'))"
  PYTHONPATH="$ROOT" python "$ROOT/benchmarks/bench_speed.py" "$@" 2>&1 | grep -v -i warning
done
