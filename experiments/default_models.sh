#!/usr/bin/env bash
# Rebuilds the committed default models (jaxsc/assets/models/) on the vessel
# family, as they were made on the 2-core CPU (docs/default_models.md):
#
#   bash experiments/default_models.sh data   # ~60 min: train/val/test, stress, tuning, more objects
#   T32="--config.model.sizes.unet_start=32"
#   HEADS=trinary EXTRA="$T32" STEPS=5500 bash experiments/default_models.sh train
#   HEADS=trinary EXTRA="$T32" STEPS=9000 bash experiments/default_models.sh train
#                                    # 110 min, then resumed: 68 min, alone
#   then 2,000 steps of fine-tuning with handle queries (22 min), 3,000
#   steps of the binary model from those weights (42 min), 2,000 more of
#   the trinary model on stretched views (25 min) and 2,500 more of both
#   with a wider stretch (63 min, both at once), 3,000 more of both on
#   800 more objects (71 min, both at once), 3,000 more on 1,600
#   further objects (64 min, both at once) and 3,000 more on 1,600 again
#   (55 min, both at once): the jaxsc train commands of the README and
#   docs/default_models.md; the last runs' model_best.* (runs/more3/<head>/)
#   are copied to runs/<head>/ before `tune`
#   bash experiments/default_models.sh tune   # thresholds on the tuning set
#   bash experiments/default_models.sh eval   # test and stress tables
#
# A second `train` resumes each run from its last checkpoint with the
# cosine schedule stretched to the new STEPS (a warm restart; the resume
# keeps the optimizer, the data stream and the best score so far). The
# 16-channel binary model committed until 2026-12-25 ran 3,800 steps, then
# 450 with STEPS=7600, then STEPS=6800 to the end, then STEPS=10000
# (docs/default_models.md; both heads at once then, one core each, as HEADS
# unset still does). A fourth stage, STEPS=13000, gained nothing and was
# not adopted. The committed
# trinary model has a 32-channel U-Net and ran alone on both cores (two
# runs at once contend for memory bandwidth: 0.53 steps/s each).
#
# then copy runs/<head>/model_best.{npz,json} to jaxsc/assets/models/<head>.*
# (docs/default_models.md has the tables this makes).
#
# DATA and RUNS (default data/, runs/) say where the datasets and runs go.
# The committed models are procedural-only: no mesh downloads.
set -euo pipefail
# Every step calls the `jaxsc` command: fail at once, not after an hour.
command -v jaxsc > /dev/null || {
  echo "$0: no jaxsc command on PATH; activate the environment that has" \
       "jaxsc installed (. .venv/bin/activate)" >&2; exit 1; }

DATA=${DATA:-data}
RUNS=${RUNS:-runs}
STEPS=${STEPS:-3800}
# Extra `jaxsc train` flags for the runs, e.g. a larger model:
#   RUNS=runs/u32 EXTRA="--config.model.sizes.unet_start=32" STEPS=4800 ...
read -r -a EXTRA_FLAGS <<< "${EXTRA:-}"
# The heads to train: both at once by default, or one alone.
read -r -a HEAD_LIST <<< "${HEADS:-trinary binary}"
CONFIG="cpu_vessels:candidate=planes64,schedule=cosine,steps=${STEPS}"
# One thread per run, so that the two runs share the two cores evenly.
SINGLE="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
# glibc's malloc hands every large freed buffer back to the kernel, and
# faulting in fresh zeroed pages cost a third of each training step here
# (~50,000 page faults/s, 30 % system time); tcmalloc keeps them.
# apt install libtcmalloc-minimal4; runs without it are only slower.
TCMALLOC=/usr/lib/x86_64-linux-gnu/libtcmalloc_minimal.so.4
if [ -e "$TCMALLOC" ]; then export LD_PRELOAD="$TCMALLOC${LD_PRELOAD:+:$LD_PRELOAD}"; fi

case "${1:-}" in
  data)
    jaxsc data -o "$DATA/vessels" --family vessels --num_objects 600 \
      --views_per_object 8 --workers 2 --quiet
    jaxsc data -o "$DATA/vessels_stress" --family vessels \
      --family_split stress --num_objects 40 --views_per_object 8 --seed 7 \
      --workers 2 --quiet
    # The tuning set: 300 new objects of the training ranges, 2 views each,
    # all of them in one split. The 60 validation objects hold 4 jugs, too
    # few to tell how often a jug's hidden handle is covered (the hardest
    # kind: 69 % of it at tau_u 0.01 on the test split, mugs 99 %).
    jaxsc data -o "$DATA/vessels_tune" --family vessels --num_objects 300 \
      --views_per_object 2 --view_split 0,1,0 --seed 11 --workers 2 --quiet
    # 800 more training objects, 4 views each, all in the training split:
    # the last fine-tuning's `--config.data.extra_directories` (12 min).
    jaxsc data -o "$DATA/vessels_more" --family vessels --num_objects 800 \
      --views_per_object 4 --instance_split 1,0,0 --view_split 1,0,0 \
      --seed 31 --workers 2 --quiet
    # 1,600 further training objects, 2 views each (seed 41; 33 min beside
    # other work): the extra directory of the fine-tuning after that.
    jaxsc data -o "$DATA/vessels_more2" --family vessels --num_objects 1600 \
      --views_per_object 2 --instance_split 1,0,0 --view_split 1,0,0 \
      --seed 41 --workers 2 --quiet
    # 1,600 more again (seed 51; 25 min): the last fine-tuning's third
    # extra directory.
    jaxsc data -o "$DATA/vessels_more3" --family vessels --num_objects 1600 \
      --views_per_object 2 --instance_split 1,0,0 --view_split 1,0,0 \
      --seed 51 --workers 2 --quiet
    ;;
  train)
    mkdir -p "$RUNS"
    # A run alone keeps XLA's threads on every core.
    threads="$SINGLE"; [ "${#HEAD_LIST[@]}" -eq 1 ] && threads=""
    for head in "${HEAD_LIST[@]}"; do
      classes=3; [ "$head" = binary ] && classes=1
      XLA_FLAGS="$threads" nohup jaxsc train --config="$CONFIG" \
        --workdir="$RUNS/$head" --config.data.directory="$DATA/vessels" \
        --config.model.num_classes=$classes --config.train.learning_rate=6e-4 \
        --config.eval.every=500 "${EXTRA_FLAGS[@]}" > "$RUNS/$head.log" 2>&1 &
    done
    wait
    ;;
  tune)
    # Both sweeps at once, one core each.
    for pair in trinary:trinary binary:gradient; do
      head=${pair%%:*}; method=${pair##*:}
      XLA_FLAGS="$SINGLE" jaxsc sweep --model="$RUNS/$head/model_best.npz" \
        --method="$method" --dataset="$DATA/vessels_tune" --protocol=view \
        --split=val --write_model --quiet \
        --output="$RUNS/sweep_$head" > "$RUNS/sweep_$head.log" 2>&1 &
    done
    wait
    ;;
  eval)
    # Test and stress at once, one core each. The safe pair shares the iou
    # pair's tau, hence its meshes: only the iou run of the test split
    # extracts them (Chamfer-L1). The stress objects are never trained on:
    # all their views count, and the novel-view train split spreads over
    # every one of them.
    # --uncertain_cells=0: the tables have no uncertain-region Chamfer
    # (rebuilding each object's true region costs ~20 s on this CPU).
    common=(--model="$RUNS/trinary/model_best.npz"
            --model="$RUNS/binary/model_best.npz"
            --method=trinary --method=gradient --max_views="${VIEWS:-240}"
            --uncertain_cells=0
            --quiet)
    (XLA_FLAGS="$SINGLE" jaxsc evaluate "${common[@]}" --operating_point=iou \
       --dataset="$DATA/vessels" --protocol=instance --split=test \
       --output="$RUNS/eval_test_iou"
     XLA_FLAGS="$SINGLE" jaxsc evaluate "${common[@]}" --operating_point=safe \
       --nochamfer --dataset="$DATA/vessels" --protocol=instance \
       --split=test --output="$RUNS/eval_test_safe") \
      > "$RUNS/eval_test.log" 2>&1 &
    XLA_FLAGS="$SINGLE" jaxsc evaluate "${common[@]}" --operating_point=safe \
      --nochamfer --dataset="$DATA/vessels_stress" --protocol=view \
      --split=train --output="$RUNS/eval_stress_safe" \
      > "$RUNS/eval_stress.log" 2>&1 &
    wait
    python experiments/quality_table.py \
      --eval=test_safe="$RUNS/eval_test_safe" \
      --eval=test_iou="$RUNS/eval_test_iou" \
      --eval=stress_safe="$RUNS/eval_stress_safe" \
      --output="$RUNS/quality.md" --compact="$RUNS/quality_readme.md"
    ;;
  *)
    echo "usage: $0 data|train|tune|eval" >&2
    exit 2
    ;;
esac
