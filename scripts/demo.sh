#!/usr/bin/env bash
# The end-to-end demo on the shipped box: gen_data -> train the flow-head refiner, the scorer and the segmenter
# (size=cpu, short schedules) -> track generated sequences (overlay video) -> eval, printing the tables. Its
# stages' times on each CPU kind: docs/results.md#the-demo-scriptsdemosh. Rerun after an interruption: data
# generation and training resume where they stopped.
# Held-out protocol (rgbtrack/eval/heldout.py): the training data is gen_data's seed 0, like the shipped
# bundle's, so both are evaluated on one sequence of the new pool (seed 1000, same renderer) and one of the
# other renderer (the same seed-1000 scenes drawn by pyrender with MSAA and shadows); neither shares a seed with any training data.
# Override from the environment: IMAGES, REFINER_STEPS, SCORER_STEPS, SEGMENTER_STEPS, DATA, RUNS, PY, OTHER_RENDERER,
# PRECISION (the three trainings': auto = bf16 on AVX-512 / AMX CPUs, fp32 elsewhere; or fp32 / bf16 everywhere).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
DATA=${DATA:-data/demo}
RUNS=${RUNS:-runs/demo}
IMAGES=${IMAGES:-2000}
REFINER_STEPS=${REFINER_STEPS:-3000}
SCORER_STEPS=${SCORER_STEPS:-1500}
SEGMENTER_STEPS=${SEGMENTER_STEPS:-2000}
OTHER_RENDERER=${OTHER_RENDERER:-pyrender_hq}
PRECISION=${PRECISION:-auto}
SHIPPED=rgbtrack/assets/bundles/box_cpu.pt

start=$(date +%s)
"$PY" -m rgbtrack.gen_data n="$IMAGES" out="$DATA/train" object_set=box scene=near workers=2 seed=0
"$PY" -m rgbtrack.train model=refiner data="$DATA/train" out="$RUNS/refiner" train.max_steps="$REFINER_STEPS" \
  trainer.precision="$PRECISION"
"$PY" -m rgbtrack.train model=scorer data="$DATA/train" out="$RUNS/scorer" train.max_steps="$SCORER_STEPS" \
  train.batch_size=24 trainer.precision="$PRECISION"
"$PY" -m rgbtrack.train model=segmenter data="$DATA/train" out="$RUNS/segmenter" train.max_steps="$SEGMENTER_STEPS" \
  train.lr=1e-3 trainer.precision="$PRECISION"
"$PY" -m rgbtrack.export refiner="$RUNS/refiner" scorer="$RUNS/scorer" segmenter="$RUNS/segmenter" \
  out="$RUNS/bundle.pt"
# One sequence per held-out set, seeds from both bundles' training pools (refused if either shares one)
sets=$("$PY" -m rgbtrack.eval.heldout make bundle="$RUNS/bundle.pt,$SHIPPED" root="$DATA/heldout" \
  sets=new_pool,other_renderer mode=sequence n=1 other_renderer="$OTHER_RENDERER" object_set=box)
read -r new_pool other_renderer <<<"$sets"
# overwrite=true: a rerun of the demo tracks into the same folders again (track refuses a non-empty out=)
for set in new_pool other_renderer; do
  seq=${!set}/sequences/000000
  for b in "$RUNS/bundle.pt" "$SHIPPED"; do
    name=$([ "$b" = "$RUNS/bundle.pt" ] && echo demo || echo shipped)
    video=$([ "$set" = new_pool ] && echo true || echo false)
    "$PY" -m rgbtrack.track seq="$seq" bundle="$b" out="$RUNS/track/$set/$name/000000" units=m video="$video" \
      overwrite=true
  done
done
# untrained weights on the same input: what training buys (the new pool's sequence only, to keep the time)
"$PY" -m rgbtrack.track seq="$new_pool/sequences/000000" bundle="$RUNS/bundle.pt" \
  out="$RUNS/track/new_pool/demo_untrained/000000" units=m untrained=true overwrite=true
for set in new_pool other_renderer; do
  "$PY" -m rgbtrack.eval pred="$RUNS/track/$set" gt="${!set}" out="$RUNS/eval/$set"
done
echo "demo: $(( $(date +%s) - start )) s; overlay video: $RUNS/track/new_pool/demo/000000/overlay.mp4"
for set in new_pool other_renderer; do
  echo "## $set: ${!set}"
  cat "$RUNS/eval/$set/table_tracking.md"
done
echo "## ADD-S AUC, all frames pooled"
"$PY" -m rgbtrack.eval.heldout table new_pool="$RUNS/eval/new_pool" other_renderer="$RUNS/eval/other_renderer"
