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
for name in $panels; do
  dir="$out/$name-s$scale"
  if [[ -f "$dir/SHA256SUMS" ]] && (cd "$dir" && sha256sum -c --quiet SHA256SUMS); then
    echo "== $name: finished ($dir)"; continue
  fi
  echo "== $name (scale $scale)"
  if [[ -d "$dir" ]]; then
    python experiments/figures.py --resume "$dir" --no-progress
  else
    python experiments/figures.py "$name" --scale "$scale" --out "$dir" --no-progress
  fi
done
echo "figures under $out/"
