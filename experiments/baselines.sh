#!/usr/bin/env bash
# Trains the two voxel baselines shipped as jaxsc/assets/models/{dropout,vae}
# on the vessel recipe of the default models, CPU-sized (docs/baselines.md):
#
#   bash experiments/default_models.sh data   # the datasets, if not there
#   bash experiments/baselines.sh train       # dropout beside flow -> vae
#   bash experiments/baselines.sh tune        # thresholds on val, --write_model
#
# then copy runs/<name>/model_best.{npz,json} to jaxsc/assets/models/<name>.*
# The VAE needs its box flow first: runs/realnvp trains on one core while
# the dropout net trains on the other, and the VAE starts when it is done
# (fewer steps, so that both end together: ~55 min on this 2-core CPU).
#
# DATA and RUNS (default data/, runs/) say where the datasets and runs go.
set -euo pipefail
# Every step calls the `jaxsc` command: fail at once, not after an hour.
command -v jaxsc > /dev/null || {
  echo "$0: no jaxsc command on PATH; activate the environment that has" \
       "jaxsc installed (. .venv/bin/activate)" >&2; exit 1; }

DATA=${DATA:-data}
RUNS=${RUNS:-runs}
STEPS=${STEPS:-10000}
VAE_STEPS=${VAE_STEPS:-7000}
FLOW_STEPS=${FLOW_STEPS:-1500}
# One thread per run, so that two runs share the two cores evenly.
SINGLE="--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
# tcmalloc keeps freed buffers (experiments/default_models.sh says why).
TCMALLOC=/usr/lib/x86_64-linux-gnu/libtcmalloc_minimal.so.4
if [ -e "$TCMALLOC" ]; then export LD_PRELOAD="$TCMALLOC${LD_PRELOAD:+:$LD_PRELOAD}"; fi
export XLA_FLAGS="$SINGLE"
common=(--config.data.directory="$DATA/vessels")

case "${1:-}" in
  train)
    jaxsc train --config="jaxsc/configs/dropout.py:size=cpu,steps=$STEPS" \
      --workdir="$RUNS/dropout" "${common[@]}" > "$RUNS/dropout.log" 2>&1 &
    (jaxsc train --config="jaxsc/configs/realnvp.py:size=cpu,steps=$FLOW_STEPS" \
       --workdir="$RUNS/realnvp" "${common[@]}"
     jaxsc train --config="jaxsc/configs/vae.py:size=cpu,steps=$VAE_STEPS" \
       --workdir="$RUNS/vae" "${common[@]}" \
       --config.train.flow_params="$RUNS/realnvp/model_best.npz") \
      > "$RUNS/vae.log" 2>&1 &
    wait
    ;;
  tune)
    # Both sweeps at once, one core each; 20 samples a view as the paper.
    for method in dropout vae; do
      jaxsc sweep --model="$RUNS/$method/model_best.npz" --method="$method" \
        --dataset="$DATA/vessels" --protocol=instance --split=val \
        --max_views="${VIEWS:-120}" --write_model --quiet \
        --output="$RUNS/sweep_$method" > "$RUNS/sweep_$method.log" 2>&1 &
    done
    wait
    ;;
  *)
    echo "usage: $0 train|tune" >&2
    exit 2
    ;;
esac
