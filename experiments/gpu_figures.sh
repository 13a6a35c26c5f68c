#!/usr/bin/env bash
# Every panel of the paper at its full protocol (scale 1, PPO included), for a GPU (or a long
# CPU night): one figures.py run per panel, each in its own folder under $OUT. A panel already
# finished is skipped; one interrupted (Ctrl-C, a kill, a lost machine) is resumed from its last
# good checkpoint, so running this script again continues where it stopped.
#
#   bash experiments/gpu_figures.sh                       # all panels
#   PANELS="decay-h64 bias" bash experiments/gpu_figures.sh
#   OUT=runs/figures SCALE=0.5 bash experiments/gpu_figures.sh
#
# Not yet run on a GPU: none has been lent to this project (see REPRODUCTION.md for what ran
# on the 2-core CPU and at which scale).
set -euo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-runs/figures}"
scale="${SCALE:-1.0}"
panels="${PANELS:-$(python experiments/figures.py --list | awk 'NF && $0 !~ /^ / {print $1}')}"
mkdir -p "$out"
python -c "import jax; print('devices:', jax.devices())"
# Several GPUs: one process per GPU, the panel's trajectories split over them
# (experiments/local_processes.sh). PPO runs in one process only, so there it is left out of the
# panels (--no-ppo) and runs once at the end on one GPU: experiments/run.py --methods ppo.
gpus=$(nvidia-smi -L 2>/dev/null | grep -c '^GPU' || true)
launch=()
ppo=()
if [[ "${gpus:-0}" -gt 1 ]]; then
  launch=(env N="$gpus" GPUS=1 bash experiments/local_processes.sh)
  ppo=(--no-ppo)
  echo "$gpus GPUs: one process each"
fi
for name in $panels; do
  dir="$out/$name-s$scale"
  if [[ -f "$dir/SHA256SUMS" ]] && (cd "$dir" && sha256sum -c --quiet SHA256SUMS); then
    echo "== $name: finished ($dir)"; continue
  fi
  echo "== $name (scale $scale)"
  if [[ -d "$dir" ]]; then
    "${launch[@]}" python experiments/figures.py --resume "$dir" --no-progress
  else
    "${launch[@]}" python experiments/figures.py "$name" --scale "$scale" --out "$dir" --no-progress "${ppo[@]}"
  fi
done
if [[ ${#ppo[@]} -gt 0 && ! -f "$out/ppo-cartpole/SHA256SUMS" ]]; then
  echo "== PPO on cartpole (one GPU)"
  if [[ -d "$out/ppo-cartpole" ]]; then
    CUDA_VISIBLE_DEVICES=0 python experiments/run.py --resume "$out/ppo-cartpole" --no-progress
  else
    CUDA_VISIBLE_DEVICES=0 python experiments/run.py --env cartpole --methods ppo \
      --out "$out/ppo-cartpole" --no-progress
  fi
fi
echo "figures under $out/"
