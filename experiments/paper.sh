#!/usr/bin/env bash
# The paper's experiments on the committed models (docs/paper_results.md):
#
#   bash experiments/default_models.sh data    # the datasets, if not there
#   bash experiments/paper.sh eval      # novel instances, both view sets, ~40 min
#   bash experiments/paper.sh data_views  # new views of every object, ~18 min
#   UNIFORM_VIEWS=96 ALL_VIEWS=96 bash experiments/paper.sh eval_views
#                                       # novel views, both view sets, ~40 min
#   bash experiments/paper.sh tables    # docs/paper/tables.{md,json}
#   bash experiments/paper.sh figures   # docs/paper/*.png
#
# The four methods are the committed models by name (trinary, binary with
# the gradient rule, dropout, vae), each at its IoU-tuned thresholds; the
# baselines are trained and tuned by experiments/baselines.sh. Each
# protocol is evaluated twice: on test views drawn from the uniform view
# distribution (the paper's) and on all test views (ours: half from the
# side opposite the handle).
#
# Novel instances are the test objects, never trained on. Novel views are
# new views of the objects the models were trained on: data_views
# regenerates the dataset from the same seed with 10 views per object
# instead of 8, which leaves every object, its query points and its first
# 8 views as they were (the models' training views) and adds views 8 and 9,
# the novel-view test split (--view_split 0.8,0,0.2). eval_views scores
# those of the novel-instance training objects (--objects=train).
#
# DATA and RUNS (default data/, runs/) say where the datasets and runs go.
set -euo pipefail
# Every step calls the `jaxsc` command: fail at once, not after an hour.
command -v jaxsc > /dev/null || {
  echo "$0: no jaxsc command on PATH; activate the environment that has" \
       "jaxsc installed (. .venv/bin/activate)" >&2; exit 1; }

DATA=${DATA:-data}
RUNS=${RUNS:-runs}
OUT=${OUT:-docs/paper}
SINGLE="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
TCMALLOC=/usr/lib/x86_64-linux-gnu/libtcmalloc_minimal.so.4
if [ -e "$TCMALLOC" ]; then export LD_PRELOAD="$TCMALLOC${LD_PRELOAD:+:$LD_PRELOAD}"; fi
# The methods, as model:method pairs; METHODS="trinary:trinary" re-evaluates
# one model after it changed (tables then take its folder before the old
# one, paper_tables.py --eval NAME=NEW,OLD).
models=()
for pair in ${METHODS:-trinary:trinary binary:gradient dropout:dropout vae:vae}; do
  models+=(--model="${pair%%:*}" --method="${pair##*:}")
done

# Both view sets of one protocol at once, one core each, into
# $RUNS/paper/<name>_uniform and <name>_ours: evaluate NAME ARGS...
# --uncertain_cells=32: the true region's mesh is rebuilt per view (~12 s
# on this CPU at 32 nodes per object size).
evaluate() {
  local name=$1
  shift
  local common=("${models[@]}" "$@" --split=test --operating_point=iou
                --uncertain_cells=32 --quiet)
  XLA_FLAGS="$SINGLE" jaxsc evaluate "${common[@]}" --views=uniform \
    --max_views="${UNIFORM_VIEWS:-120}" --output="$RUNS/paper/${name}_uniform" \
    > "$RUNS/paper_${name}_uniform.log" 2>&1 &
  XLA_FLAGS="$SINGLE" jaxsc evaluate "${common[@]}" --views=all \
    --max_views="${ALL_VIEWS:-160}" --output="$RUNS/paper/${name}_ours" \
    > "$RUNS/paper_${name}_ours.log" 2>&1 &
  wait
}

case "${1:-}" in
  eval)
    evaluate instance --dataset="$DATA/vessels" --protocol=instance
    ;;
  data_views)
    jaxsc data -o "$DATA/vessels_views" --family vessels --num_objects 600 \
      --views_per_object 10 --view_split 0.8,0,0.2 --workers 2 --quiet
    ;;
  eval_views)
    evaluate view --dataset="$DATA/vessels_views" --protocol=view \
      --objects=train
    ;;
  tables)
    python experiments/paper_tables.py \
      --eval=instance_uniform="$RUNS/paper/instance_uniform" \
      --eval=instance_ours="$RUNS/paper/instance_ours" \
      --eval=view_uniform="$RUNS/paper/view_uniform" \
      --eval=view_ours="$RUNS/paper/view_ours" \
      --output="$OUT/tables.md"
    ;;
  figures)
    # The sweeps are the tuning runs (default_models.sh / baselines.sh tune).
    python experiments/paper_figures.py sweeps \
      --sweep=trinary="$RUNS/sweep_trinary" \
      --sweep=gradient="$RUNS/sweep_binary" \
      --sweep=dropout="$RUNS/sweep_dropout" --sweep=vae="$RUNS/sweep_vae" \
      --output="$OUT"
    for figure in slice qualitative; do
      python experiments/paper_figures.py "$figure" "${models[@]}" \
        --dataset="$DATA/vessels" --protocol=instance --split=test \
        --operating_point=iou --output="$OUT"
    done
    ;;
  *)
    echo "usage: $0 eval|data_views|eval_views|tables|figures" >&2
    exit 2
    ;;
esac
