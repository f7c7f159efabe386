#!/usr/bin/env bash
# Regenerate everything in experiments/results/ that REPORT.md cites, from the repository
# root: bash experiments/regenerate.sh [accuracy|sweeps|offstudio|timing|all]  (default: all).
# Accuracy and sweeps first; the timing scripts last, on an otherwise idle machine.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
MV=.venv/bin/mvmocap
RES=experiments/results
what=${1:-all}

sweep() {  # sweep NAME METRIC... [-- EXTRA OVERRIDES]
  local name=$1; shift
  local metrics=() extra=()
  while [ $# -gt 0 ] && [ "$1" != "--" ]; do metrics+=(--metric "$1"); shift; done
  [ "${1:-}" = "--" ] && { shift; extra=("$@"); }
  local dir=multirun/regenerate/$name
  rm -rf "$dir"
  local exp=${name%_background}
  $MV run "+experiment=$exp" hydra/launcher=joblib output.artefacts=false \
    output.progress=false "hydra.sweep.dir=$dir" "${extra[@]}" >/dev/null
  $MV aggregate "$dir" "${metrics[@]}"
  rm -rf "${RES:?}/sweeps/$name" && mkdir -p "$RES/sweeps/$name"
  cp "$dir"/aggregate.csv "$dir"/*.png "$RES/sweeps/$name/"
}

if [ "$what" = accuracy ] || [ "$what" = all ]; then
  $PY experiments/paper/figures.py
  $PY experiments/paper/results_table.py
  $PY experiments/compare_projection.py
fi
if [ "$what" = sweeps ] || [ "$what" = all ]; then
  sweep k_sweep segmentation.voxel_accuracy segmentation.voxel_accuracy_touching \
    segmentation.mask_iou
  sweep resolution_sweep segmentation.voxel_accuracy reconstruction.completeness \
    reconstruction.excess
  sweep cameras_sweep segmentation.voxel_accuracy reconstruction.excess pose.mpjpe_mm
  sweep particles_sweep pose.mpjpe_mm pose.pck100
  sweep noise_sweep segmentation.voxel_accuracy blobs.part_accuracy pose.mpjpe_mm
  sweep noise_sweep_background silhouette.iou reconstruction.excess \
    segmentation.voxel_accuracy pose.mpjpe_mm -- silhouette=background
fi
if [ "$what" = offstudio ] || [ "$what" = all ]; then
  # the varied studio (both blob plugins), four-camera rigs, the real recording
  $PY experiments/generalisation.py --quick --no-sheet --tag quick
  $PY experiments/generalisation.py --quick --no-sheet --pipeline silhouette=background \
    blobs=keypoints --set dataset.keypoints.format=halpe26 --tag quick_keypoints
  $PY experiments/few_cameras.py --frames 20 --variants base --rigs 4:ring 4:corners \
    --seeds 0 1 2 --tag reach
  $PY experiments/few_cameras.py --frames 20 --variants base --rigs 4:ring 5:ring 6:ring \
    8:ring 12:ring 4:corners 4:half 4:wall --tag counts
  $PY experiments/real_recording.py
fi
if [ "$what" = timing ] || [ "$what" = all ]; then
  $PY experiments/paper/table1.py
  $PY experiments/benchmark.py
fi
