#!/usr/bin/env bash
# The paper's pen and peg comparison (MPQ(λ), MPPI-true, MPPI-biased; 3 seeds, 30 fixed
# validation starts, the paper's K, H and MPPI settings) on one GPU, sized to finish in about
# 10 minutes of wall time: each task gets a budget of training steps (below) instead of the
# paper's 75k, which is sequential work no single GPU does in 10 minutes (75k real steps x H
# sequential model steps x substeps). FULL=1 runs the paper's 75k steps per seed.
#
#   bash experiments/gpu_comparison.sh            # writes runs/gpu-<time>/{peg,pen}/
#   FULL=1 bash experiments/gpu_comparison.sh
#
# Each task's results are the usual results.json, curves.csv and curves.png. A task still running
# when its time limit (PEG_LIMIT_S / PEN_LIMIT_S) is reached is stopped with SIGTERM, which
# checkpoints it: `python experiments/run.py --resume DIR` finishes it later.
set -euo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-runs/gpu-$(date +%Y%m%d-%H%M%S)}"
mkdir -p "$out"
if [[ "${FULL:-0}" == "1" ]]; then
  peg_steps=75000; pen_steps=75000
else
  peg_steps="${PEG_STEPS:-9000}"; pen_steps="${PEN_STEPS:-6000}"
fi
python -c "import jax; print('devices:', jax.devices())"
for task in peg pen; do
  steps_var="${task}_steps"; limit_var="$(echo "$task" | tr a-z A-Z)_LIMIT_S"
  limit="${!limit_var:-290}"
  [[ "${FULL:-0}" == "1" ]] && limit=0
  echo "== $task: ${!steps_var} steps per seed, limit ${limit}s"
  cmd=(python experiments/run.py --env "$task" --methods mpq,mppi-true,mppi-biased
       --steps "${!steps_var}" --eval-every 3000 --seeds 3 --out "$out/$task" --no-progress)
  if [[ "$limit" == "0" ]]; then "${cmd[@]}"; else timeout --signal=TERM "$limit" "${cmd[@]}" || true; fi
done
echo "results under $out/"
