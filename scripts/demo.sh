#!/usr/bin/env bash
# The end-to-end demo on the shipped box, about 20 minutes on 2 cores: gen_data -> train (size=cpu,
# short schedules) -> track a generated sequence (overlay video) -> eval, printing the table.
# Override from the environment: IMAGES, REFINER_STEPS, SCORER_STEPS, DATA, RUNS, PY.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
DATA=${DATA:-data/demo}
RUNS=${RUNS:-runs/demo}
IMAGES=${IMAGES:-2000}
REFINER_STEPS=${REFINER_STEPS:-4000}
SCORER_STEPS=${SCORER_STEPS:-1500}

start=$(date +%s)
"$PY" -m rgbtrack.gen_data n="$IMAGES" out="$DATA/train" object_set=box scene=near workers=2
"$PY" -m rgbtrack.train model=refiner data="$DATA/train" out="$RUNS/refiner" train.max_steps="$REFINER_STEPS"
"$PY" -m rgbtrack.train model=scorer data="$DATA/train" out="$RUNS/scorer" train.max_steps="$SCORER_STEPS" \
  train.batch_size=24
"$PY" -m rgbtrack.export refiner="$RUNS/refiner" scorer="$RUNS/scorer" out="$RUNS/bundle.pt"
"$PY" -m rgbtrack.gen_data n=1 mode=sequence out="$DATA/sequences" object_set=box seed=1
# overwrite=true: a rerun of the demo tracks into the same folders again (track refuses a non-empty out=)
for b in "$RUNS/bundle.pt" rgbtrack/assets/bundles/box_cpu.pt; do
  name=$([ "$b" = "$RUNS/bundle.pt" ] && echo demo || echo shipped)
  "$PY" -m rgbtrack.track seq="$DATA/sequences/sequences/000000" bundle="$b" out="$RUNS/track/$name/000000" \
    units=m video=true overwrite=true
done
"$PY" -m rgbtrack.track seq="$DATA/sequences/sequences/000000" bundle="$RUNS/bundle.pt" \
  out="$RUNS/track/demo_untrained/000000" units=m untrained=true overwrite=true
"$PY" -m rgbtrack.eval pred="$RUNS/track" gt="$DATA/sequences" out="$RUNS/eval"
echo "demo: $(( $(date +%s) - start )) s; overlay video: $RUNS/track/demo/000000/overlay.mp4"
cat "$RUNS/eval/table_tracking.md"
