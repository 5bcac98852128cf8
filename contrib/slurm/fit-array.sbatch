#!/bin/bash
# Re-fits a corpus as a SLURM array, one GPU per array task (ask for it with --gres, as
# your cluster names it):
#
#   sbatch --array=0-63 --gres=gpu:1 contrib/slurm/fit-array.sbatch SOURCE OUT_DIR [fit options...]
#
# SOURCE is what `ehm-gpu fit --batch` takes (a folder of take folders or a manifest; for an
# Ego-Exo4D release pass "" and `--egoexo ROOT --keypoints DIR` among the options). Each array
# task fits its shard (from SLURM_ARRAY_TASK_ID / SLURM_ARRAY_TASK_COUNT) into OUT_DIR; takes
# already fitted with the same inputs and options are skipped, so resubmitting the same command
# finishes what a failed or killed task left. Then: `ehm-gpu batch-summary OUT_DIR`.
# Set EHM_GPU to the ehm-gpu binary if it is not on PATH.
#SBATCH --job-name=ehm-fit
#SBATCH --cpus-per-task=4
#SBATCH --mem=16G
#SBATCH --time=12:00:00
set -euo pipefail
if [ $# -lt 2 ]; then
  echo "usage: sbatch --array=0-N fit-array.sbatch SOURCE OUT_DIR [fit options...]" >&2
  exit 2
fi
source=$1
out=$2
shift 2
bin=${EHM_GPU:-ehm-gpu}
# A headless node has no XDG_RUNTIME_DIR; give the GPU drivers a private one.
if [ -z "${XDG_RUNTIME_DIR:-}" ]; then
  export XDG_RUNTIME_DIR=$(mktemp -d)
  chmod 700 "$XDG_RUNTIME_DIR"
fi
echo "array task ${SLURM_ARRAY_TASK_ID:-?} of ${SLURM_ARRAY_TASK_COUNT:-?} on $(hostname)"
if [ -n "$source" ]; then
  exec "$bin" fit --batch "$source" --out-dir "$out" "$@"
else
  exec "$bin" fit --batch --out-dir "$out" "$@"
fi
