#!/usr/bin/env bash
# Warm one-view `jaxsc complete` processes of two checkouts, in turns.
#
#   git worktree add /tmp/base <rev>
#   bash benchmarks/ab_process.sh /tmp/base [TURNS]
#
# Each checkout gets its own compilation cache and stored programs (their
# digests hold each one's source), filled by two processes first; then
# TURNS pairs (default 8), base first in each, print "<side> <wall s>
# <user s> <sys s>" per process. The view is `bm_process`'s PLY; the model
# the committed trinary one. In turns, so that the machine's fast and slow
# spells hit both sides alike.
set -euo pipefail
base=$(cd "$1" && pwd)
main=$(cd "$(dirname "$0")/.." && pwd)
turns=${2:-8}
work=$(mktemp -d)
export work
trap 'rm -rf "$work"' EXIT
export JAX_PLATFORMS=cpu
python -c "import sys; sys.path[:0] = ['$main/benchmarks', '$main/tests']
import bm_process; bm_process._view_ply('$work/view.ply')"
run() {  # side root output
  (cd "$2" && PYTHONPATH="$2" JAXSC_COMPILATION_CACHE="$work/cache_$1" \
    python -m jaxsc.cli.main complete "$work/view.ply" -o "$work/$3" --quiet)
}
for side in base main; do
  root=$base; [ "$side" = main ] && root=$main
  run "$side" "$root" "warm_$side"; run "$side" "$root" "warm_$side"
done
for turn in $(seq 1 "$turns"); do
  for side in base main; do
    root=$base; [ "$side" = main ] && root=$main
    /usr/bin/time -f "$side %e %U %S" bash -c "$(declare -f run); run $side $root out_${side}_$turn"
  done
done
