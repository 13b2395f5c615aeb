#!/usr/bin/env bash
# Rebuilds the committed default models (jaxsc/assets/models/) on the vessel
# family, as they were made on the 2-core CPU (docs/default_models.md):
#
#   bash experiments/default_models.sh data   # ~10 min: train/val/test + stress
#   bash experiments/default_models.sh train  # both models at once, ~2 h
#   bash experiments/default_models.sh tune   # thresholds on val, into runs/
#   bash experiments/default_models.sh eval   # test and stress tables
#
# DATA and RUNS (default data/, runs/) say where the datasets and runs go.
# The committed models are procedural-only: no mesh downloads.
set -euo pipefail

DATA=${DATA:-data}
RUNS=${RUNS:-runs}
STEPS=${STEPS:-4200}
CONFIG="cpu_vessels:candidate=planes64,schedule=cosine,steps=${STEPS}"
# One thread per run, so that the two runs share the two cores evenly.
SINGLE="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"

case "${1:-}" in
  data)
    jaxsc data -o "$DATA/vessels" --family vessels --num_objects 600 \
      --views_per_object 8 --workers 2 --quiet
    jaxsc data -o "$DATA/vessels_stress" --family vessels \
      --family_split stress --num_objects 40 --views_per_object 8 --seed 7 \
      --workers 2 --quiet
    ;;
  train)
    for head in trinary binary; do
      classes=3; [ "$head" = binary ] && classes=1
      XLA_FLAGS="$SINGLE" nohup jaxsc train --config="$CONFIG" \
        --workdir="$RUNS/$head" --config.data.directory="$DATA/vessels" \
        --config.model.num_classes=$classes --config.train.learning_rate=6e-4 \
        --config.eval.every=500 > "$RUNS/$head.log" 2>&1 &
    done
    wait
    ;;
  tune)
    for pair in trinary:trinary binary:gradient; do
      head=${pair%%:*}; method=${pair##*:}
      jaxsc sweep --model="$RUNS/$head/model_best.npz" --method="$method" \
        --dataset="$DATA/vessels" --protocol=instance --split=val \
        --max_views=120 --write_model --output="$RUNS/sweep_$head"
    done
    ;;
  eval)
    # The stress objects are never trained on: all their views count, and
    # the novel-view train split spreads over every one of them.
    for name in test stress; do
      dataset="$DATA/vessels"; protocol=instance; split=test
      if [ "$name" = stress ]; then
        dataset="$DATA/vessels_stress"; protocol=view; split=train
      fi
      for point in safe iou; do
        jaxsc evaluate --model="$RUNS/trinary/model_best.npz" \
          --model="$RUNS/binary/model_best.npz" \
          --method=trinary --method=gradient --operating_point=$point \
          --dataset="$dataset" --protocol=$protocol --split=$split \
          --max_views=240 --output="$RUNS/eval_${name}_$point"
      done
    done
    ;;
  *)
    echo "usage: $0 data|train|tune|eval" >&2
    exit 2
    ;;
esac
