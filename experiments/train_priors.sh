#!/usr/bin/env bash
# Retrain the shipped priors from scratch with one command (resumable: re-run after an
# interruption and every step continues where it stopped).
#
#   bash experiments/train_priors.sh            # data + both models + export to prs_jax/weights
#
# Wall time on 2 CPU cores: data ~25 min, fields model ~1 h, flip model ~40 min.
set -euo pipefail
cd "$(dirname "$0")/.."
PRS=.venv/bin/prs
DATA=${DATA:-data}
RUNS=${RUNS:-runs}
TRAIN_SHAPES=${TRAIN_SHAPES:-280}
FLIP_SHAPES=${FLIP_SHAPES:-140}
FIELD_STEPS=${FIELD_STEPS:-10000}
FLIP_STEPS=${FLIP_STEPS:-5000}

$PRS data make --split train --shapes "$TRAIN_SHAPES" --out "$DATA/fields_train" --stages raw
$PRS data make --split val --shapes 12 --out "$DATA/fields_val" --stages raw
$PRS data make --split train --shapes "$FLIP_SHAPES" --out "$DATA/flip_train" --stages snapped
$PRS train --config experiments/configs/fields_cpu.py --data "$DATA/fields_train" \
  --workdir "$RUNS/fields" --steps "$FIELD_STEPS" --export prs_jax/weights/fields.msgpack
$PRS train --config experiments/configs/flip_cpu.py --data "$DATA/flip_train" \
  --workdir "$RUNS/flip" --steps "$FLIP_STEPS" --export prs_jax/weights/flip.msgpack
$PRS eval-priors --data "$DATA/fields_val" --priors prs_jax/weights/fields.msgpack
