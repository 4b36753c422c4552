#!/usr/bin/env bash
# The prepared accelerator check: devices, training speed of the paper-size
# model, one reduced epoch of configs/gpu.yaml (time, peak memory, the paper's
# schedule projected from it), greedy ms per map. Written for one H100, in at
# most 8 minutes: each part runs in its own process under its own time limit,
# so a slow part is cut off and the others still run.
#
# NOT YET RUN ON A GPU: no accelerator has been lent to this project. Its
# limits are guesses; the tiny mode is what the suite runs, on a CPU.
#
#   bash benchmarks/gpu_check.sh           # the check (about 8 minutes at most)
#   bash benchmarks/gpu_check.sh --tiny    # the same code paths, small, on a CPU
#
# Exit status: 0 when every part finished, else 1 (each failed part is named).
set -u
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python}
tiny=""
[ "${1:-}" = "--tiny" ] && tiny="--tiny"
# Seconds per part: 30 + 180 + 150 + 90 = 450 s of limits, the rest for starting processes.
limits="devices:30 train:180 epoch:150 greedy:90"
# Tiny: limits only against a hang (a busy CPU compiles slowly).
[ -n "$tiny" ] && limits="devices:600 train:1200 epoch:1200 greedy:1200"
failed=""
start=$(date +%s)
for entry in $limits; do
  part=${entry%%:*}
  limit=${entry##*:}
  began=$(date +%s)
  timeout --kill-after=10 "$limit" "$PYTHON" benchmarks/gpu_check.py "$part" $tiny
  rc=$?
  if [ "$rc" -ne 0 ]; then
    [ "$rc" -eq 124 ] && echo "## $part: cut off after its limit of $limit s"
    echo "## $part: FAILED (exit $rc)"
    failed="$failed $part"
  fi
  echo "## $part: $(( $(date +%s) - began )) s"
done
echo "## all parts: $(( $(date +%s) - start )) s${failed:+; failed:$failed}"
[ -z "$failed" ]
