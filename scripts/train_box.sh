#!/usr/bin/env bash
# The one-object CPU recipe on the shipped demo box: gen_data -> refiner -> scorer -> segmenter -> one bundle
# -> results. Override any of these from the environment, e.g. a 5-minute look:
# IMAGES=1000 REFINER_STEPS=300 SCORER_STEPS=300 SEGMENTER_STEPS=300
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
DATA=${DATA:-data/box}
RUNS=${RUNS:-runs/box}
IMAGES=${IMAGES:-6000}
REFINER_STEPS=${REFINER_STEPS:-16000}
SCORER_STEPS=${SCORER_STEPS:-4000}
SEGMENTER_STEPS=${SEGMENTER_STEPS:-2000}
EXTRA=${EXTRA:-}

start=$(date +%s)
"$PY" -m rgbtrack.gen_data n="$IMAGES" out="$DATA" object_set=box scene=near workers=2
"$PY" -m rgbtrack.train model=refiner data="$DATA" out="$RUNS/refiner" train.max_steps="$REFINER_STEPS" $EXTRA
"$PY" -m rgbtrack.train model=scorer data="$DATA" out="$RUNS/scorer" train.max_steps="$SCORER_STEPS" \
  train.batch_size=24 $EXTRA
"$PY" -m rgbtrack.train model=segmenter data="$DATA" out="$RUNS/segmenter" train.max_steps="$SEGMENTER_STEPS" \
  train.lr=1e-3 $EXTRA
"$PY" -m rgbtrack.export refiner="$RUNS/refiner" scorer="$RUNS/scorer" segmenter="$RUNS/segmenter" \
  out="$RUNS/bundle.pt"
echo "recipe: $(( $(date +%s) - start )) s for gen_data + refiner + scorer + segmenter + export"
"$PY" scripts/train_results.py bundle="$RUNS/bundle.pt" data="$DATA" out="$RUNS/results.json"
# Tracking with the new bundle on two gen_data sequences of the box (RGBTrack, ablations, untrained).
"$PY" scripts/track_results.py bundle="$RUNS/bundle.pt" data="${DATA}_sequences" n=2 out="$RUNS/track_results.json"
