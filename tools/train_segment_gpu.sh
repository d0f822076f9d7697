#!/usr/bin/env bash
# One resumable stretch of prior training on a CUDA machine, sized to end within about 9 minutes.
#
#     tools/train_segment_gpu.sh CATEGORY DEST [RESUME.pt]
#
# CATEGORY  mug, kitchen or chair
# DEST      folder that receives checkpoint.pt (the resume point), log.jsonl and CATEGORY.npz (the
#           best model so far, with its codebook)
# RESUME.pt the checkpoint.pt an earlier stretch wrote to its DEST; without it the run starts from
#           the shipped prior's checkpoint (weights/train/CATEGORY-quarter.checkpoint.pt) with a
#           schedule of its own
#
# Settings (environment): MINUTES of training before the checkpoint and export (default 6),
# ITERATIONS of the whole schedule (default 80000, the authors'; the lr milestones scale with it),
# BATCH (default 32, the authors'), DEVICE (default cuda; cpu runs the same steps, for a check),
# EXTRA (further `efem-np train` arguments, e.g. "--set w_consistency=0.1").
# Every stretch of one run must use the same ITERATIONS, BATCH and EXTRA: a checkpoint resumes only
# under the settings it was made with, and says which differ.
#
# The shape caches are rebuilt on the machine (about 1 GB; resumable, one worker per core). Needs
# Python with torch, numpy, scipy, numba, scikit-image, trimesh and manifold3d; open3d is not used.
set -euo pipefail

category=${1:?usage: tools/train_segment_gpu.sh CATEGORY DEST [RESUME.pt]}
dest=${2:?usage: tools/train_segment_gpu.sh CATEGORY DEST [RESUME.pt]}
resume=${3:-}
minutes=${MINUTES:-6}
iterations=${ITERATIONS:-80000}
batch=${BATCH:-32}
device=${DEVICE:-cuda}
case "$category" in
    mug|kitchen) arch=() ;;
    chair) arch=(--architecture mug) ;;  # the shipped chair prior uses the mug network
    *) echo "train_segment_gpu: CATEGORY must be mug, kitchen or chair; got '$category'" >&2; exit 2 ;;
esac
if [[ -n "$resume" && ! -f "$resume" ]]; then
    echo "train_segment_gpu: RESUME.pt '$resume' does not exist" >&2; exit 2
fi

repo=$(cd "$(dirname "$0")/.." && pwd)
cd "$repo"
export PYTHONPATH="$repo${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
workers=$(nproc)
run=runs/gpu-$category
mkdir -p runs/cache "$run.train" "$dest"

python tools/make_shape_cache.py --category "$category" --n 500 --out "runs/cache/$category-train" --workers "$workers"
python tools/make_shape_cache.py --category "$category" --n 40 --seed0 1000000 --out "runs/cache/$category-val" \
    --workers "$workers"

if [[ -n "$resume" ]]; then
    cp "$resume" "$run.train/checkpoint.pt"
    # the log goes on from the earlier stretch's, when it lies beside the checkpoint
    if [[ -f "$(dirname "$resume")/log.jsonl" ]]; then cp "$(dirname "$resume")/log.jsonl" "$run.train/"; fi
fi
python -m efem_np train --category "$category" "${arch[@]}" --cache "runs/cache/$category-train" \
    --val-cache "runs/cache/$category-val" --out "$run.npz" --iterations "$iterations" --batch "$batch" \
    --width-scale 0.25 --lr 3e-4 --device "$device" --time-limit "$minutes" --quiet \
    --init-from "weights/train/$category-quarter.checkpoint.pt" ${EXTRA:-}

cp "$run.train/checkpoint.pt" "$run.train/log.jsonl" "$dest/"
cp "$run.npz" "$dest/$category.npz"
echo "train_segment_gpu: wrote $dest/checkpoint.pt (resume point), $dest/log.jsonl and $dest/$category.npz"
