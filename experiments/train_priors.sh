#!/usr/bin/env bash
# Retrain the shipped priors from scratch with one command (resumable: re-run after an
# interruption and every step continues where it stopped).
#
#   bash experiments/train_priors.sh            # data + both models + cards in prs_jax/weights
#
# Fields data (v4, 1,026 shapes in three folders, so that each folder's seeds stay what they
# were when it was made): the 13 original families (seed 0, 300 shapes, at most 48 patches per
# shape), the five families added for real parts (seed 1, 131 shapes, 48 patches) and all 18
# families (seed 2, 613 shapes, 16 patches: fewer patches from more shapes buy variety). All
# are uncollapsed MC33 meshes (what `prs remesh` feeds the priors) at 48-192 voxels per shape,
# uniform random rotations, distance and direction labels only (--labels fields: the surface
# improvement is the flip data's, and most of a shape's time). The fields model (v5) is the joint
# DGCNN with the near-band head and the dihedral-statistics inputs
# (experiments/configs/fields_band_dihedral.py, 12,000 steps), then the low-resolution fine-tune
# (experiments/configs/fields_band_dihedral_lowres.py: 3,000 steps on 300 shapes at 48-80 voxels,
# seed 5, and a 150-shape 48-192 replay, seed 6). finish_priors.py picks the band threshold on
# held-out shapes of the fine-tune folders and writes the cards; the calibration steps at the end
# refit the card's distance map, band threshold and band probability map on held-out shapes.
# Wall time on 2 CPU cores: data ~50 min (WORKERS=2, --labels fields), fields model ~45 + 10 min,
# flip data + model ~1 h.
set -euo pipefail
cd "$(dirname "$0")/.."
PRS=.venv/bin/prs
DATA=${DATA:-data}
RUNS=${RUNS:-runs}
WORKERS=${WORKERS:-2}
FLIP_SHAPES=${FLIP_SHAPES:-140}
FIELD_STEPS=${FIELD_STEPS:-12000}
FLIP_STEPS=${FLIP_STEPS:-4000}
RAW=(--stages raw --resolution 48 192 --labels fields --workers "$WORKERS")

$PRS data make --split train --shapes 300 --seed 0 --families v1 --max-patches 48 --out "$DATA/fields_v1" "${RAW[@]}"
$PRS data make --split train --shapes 131 --seed 1 --families extra --max-patches 48 --out "$DATA/fields_extra" "${RAW[@]}"
$PRS data make --split train --shapes 613 --seed 2 --families all --max-patches 16 --out "$DATA/fields_all" "${RAW[@]}"
$PRS data make --split val --shapes 16 --out "$DATA/fields_val" "${RAW[@]}"
$PRS data make --split train --shapes "$FLIP_SHAPES" --out "$DATA/flip_train" --stages snapped \
  --resolution 48 192 --max-patches 48 --workers "$WORKERS"
$PRS train --config experiments/configs/fields_band_dihedral.py \
  --data "$DATA/fields_v1" "$DATA/fields_extra" "$DATA/fields_all" \
  --workdir "$RUNS/fields_scratch" --steps "$FIELD_STEPS" --export "$RUNS/fields_scratch.msgpack"
$PRS data make --split train --shapes 300 --seed 5 --families all --max-patches 16 --out "$DATA/ft_low" \
  --stages raw --resolution 48 80 --labels fields --workers "$WORKERS"
$PRS data make --split train --shapes 150 --seed 6 --families all --max-patches 16 --out "$DATA/ft_replay" "${RAW[@]}"
$PRS train --config experiments/configs/fields_band_dihedral_lowres.py --data "$DATA/ft_low" "$DATA/ft_replay" \
  --init "$RUNS/fields_scratch.msgpack" --workdir "$RUNS/fields"
$PRS train --config experiments/configs/flip_cpu.py --data "$DATA/flip_train" \
  --workdir "$RUNS/flip" --steps "$FLIP_STEPS"
.venv/bin/python experiments/finish_priors.py --fields-run "$RUNS/fields" --flip-run "$RUNS/flip" \
  --fields-data "$DATA/ft_low:$DATA/ft_replay" --fields-val "$DATA/fields_val" \
  --flip-data "$DATA/flip_train" --out prs_jax/weights
# the card's calibration, on shapes neither trained nor scored on (train split, dataset seed 9):
# the distance map and band threshold on patches, the band probability map on full meshes
$PRS data make --split train --shapes 24 --seed 9 --families all --out "$DATA/calibration" "${RAW[@]}"
.venv/bin/python experiments/fit_patch_calibration.py --data "$DATA/calibration" \
  --card prs_jax/weights/fields.msgpack.json --val "$DATA/fields_val"
.venv/bin/python experiments/fit_band_calibration.py --shapes 8 --resolutions 64 96 128 \
  --card prs_jax/weights/fields.msgpack.json
$PRS eval-priors --data "$DATA/fields_val" --priors prs_jax/weights/fields.msgpack
