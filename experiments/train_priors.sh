#!/usr/bin/env bash
# Retrain the shipped priors from scratch with one command (resumable: re-run after an
# interruption and every step continues where it stopped).
#
#   bash experiments/train_priors.sh            # data + both models + export to prs_jax/weights
#
# Data (v2): uncollapsed MC33 meshes (what `prs remesh` feeds the priors since the collapse is
# opt-in), 48-192 voxels per shape, uniform random rotations, at most 48 patches per shape so
# the budget buys shapes rather than patches.
# Wall time on 2 CPU cores: data ~40 min (WORKERS=2), fields model ~1 h, flip model ~40 min.
set -euo pipefail
cd "$(dirname "$0")/.."
PRS=.venv/bin/prs
DATA=${DATA:-data}
RUNS=${RUNS:-runs}
TRAIN_SHAPES=${TRAIN_SHAPES:-300}
WORKERS=${WORKERS:-2}
DATA_ARGS=(--resolution 48 192 --max-patches 48 --workers "$WORKERS")
FLIP_SHAPES=${FLIP_SHAPES:-140}
FIELD_STEPS=${FIELD_STEPS:-8000}
FLIP_STEPS=${FLIP_STEPS:-5000}

$PRS data make --split train --shapes "$TRAIN_SHAPES" --out "$DATA/fields_train" --stages raw "${DATA_ARGS[@]}"
$PRS data make --split val --shapes 16 --out "$DATA/fields_val" --stages raw --resolution 48 192 --workers "$WORKERS"
$PRS data make --split train --shapes "$FLIP_SHAPES" --out "$DATA/flip_train" --stages snapped "${DATA_ARGS[@]}"
$PRS train --config experiments/configs/fields_cpu.py --data "$DATA/fields_train" \
  --workdir "$RUNS/fields" --steps "$FIELD_STEPS" --export prs_jax/weights/fields.msgpack
$PRS train --config experiments/configs/flip_cpu.py --data "$DATA/flip_train" \
  --workdir "$RUNS/flip" --steps "$FLIP_STEPS" --export prs_jax/weights/flip.msgpack
$PRS eval-priors --data "$DATA/fields_val" --priors prs_jax/weights/fields.msgpack
