#!/usr/bin/env bash
# The PPO baseline's fairness check (figures issue, item 4) and Playground's PPO number, for one
# GPU: Brax PPO on our cartpole with our settings (--ppo-preset mpqjax, 20M steps) and with
# MuJoCo Playground's tuned CartpoleSwingup settings (--ppo-preset playground: 2048 envs, batch
# 1024, unroll 30, discount 0.995, 60.9M steps), and Playground's own settings on
# playground:CartpoleSwingup (needs pip install ".[playground]"); 3 seeds each, validated on the
# same fixed starts as every other method. A run already finished is skipped; one interrupted is
# resumed. On the 2-core CPU Playground's settings ran at 2,321 env steps/s (shared CPU):
# 7.3 h per 60.9M-step seed; this is GPU work.
#
#   bash experiments/gpu_ppo.sh    # writes runs/ppo/{cartpole-mpqjax,cartpole-playground,pg-cartpole}-seeds3/
#   RUNS=cartpole-playground SEEDS=1 bash experiments/gpu_ppo.sh   # the fairness check alone, one
#                                  # seed (a short GPU lease): runs/ppo/cartpole-playground-seeds1/
set -euo pipefail
cd "$(dirname "$0")/.."
out="${OUT:-runs/ppo}"
runs=" ${RUNS:-cartpole-mpqjax cartpole-playground pg-cartpole} "
seeds="${SEEDS:-3}"
mkdir -p "$out"
python -c "import jax; print('devices:', jax.devices())"
run() {  # NAME FLAGS...
  [[ "$runs" == *" $1 "* ]] || return 0
  local dir="$out/$1-seeds$seeds"; shift
  if [[ -f "$dir/SHA256SUMS" ]] && (cd "$dir" && sha256sum -c --quiet SHA256SUMS); then
    echo "== $dir: finished"; return
  fi
  echo "== $dir"
  if [[ -d "$dir" ]]; then python experiments/run.py --resume "$dir" --no-progress
  else python experiments/run.py --methods ppo --seeds "$seeds" --out "$dir" --no-progress "$@"; fi
}
run cartpole-mpqjax --env cartpole --ppo-preset mpqjax
run cartpole-playground --env cartpole --ppo-preset playground
if python -c "import mujoco_playground" 2>/dev/null; then
  run pg-cartpole --env playground:CartpoleSwingup
elif [[ "$runs" == *" pg-cartpole "* ]]; then
  echo "== playground:CartpoleSwingup skipped: pip install \".[playground]\""
fi
echo "results under $out/"
