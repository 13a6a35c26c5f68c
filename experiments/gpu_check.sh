#!/usr/bin/env bash
# A first check of a GPU machine, meant to fit in 10 minutes on one GPU: which devices JAX found,
# the fast tests on the GPU, the training program's speed on cartpole and peg with MJX physics,
# the default cartpole protocol without PPO (MPQ(λ) and both MPPI baselines) and PPO for a short
# budget. It installs nothing: run it in an environment made with `pip install ".[cuda12,test]"`.
#
#   bash experiments/gpu_check.sh               # writes runs/gpu-check-<time>/
#   bash experiments/gpu_check.sh --dry-run     # every step shrunk (any machine; C physics for
#                                               # the peg benchmark and the MPQ(λ) run)
#
# Each step has its own time limit (the *_S variables below, in seconds), so a slow step cannot
# eat the others' time; a run.py step stopped by its limit gets SIGTERM, which checkpoints it
# (`python experiments/run.py --resume DIR` finishes it later). OUT/summary.txt lists every step
# with its exit status and wall time; each step's output is in OUT/<step>.log.
set -uo pipefail
cd "$(dirname "$0")/.."
dry=0
for arg in "$@"; do
  case "$arg" in
    --dry-run) dry=1 ;;
    -h|--help) sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "gpu_check.sh: error: unknown argument '$arg' (only --dry-run)" >&2; exit 2 ;;
  esac
done
out="${OUT:-runs/gpu-check-$(date +%Y%m%d-%H%M%S)}"
if [[ -e "$out" && -n "$(ls -A "$out" 2>/dev/null)" ]]; then
  echo "gpu_check.sh: error: $out exists and is not empty" >&2; exit 2
fi
mkdir -p "$out"
summary="$out/summary.txt"
: > "$summary"

if [[ "$dry" == "1" ]]; then
  DEVICES_S=60; TESTS_S=300; BENCH_S=300; MPQ_S=300; PPO_S=300
  tests=(tests/test_blend.py)
  bench=(--seeds 1 --scan-steps 5 --repeats 1 --no-validation --particles 8 --horizon 4
         --devices 1)
  peg_physics=c  # compiling the peg arm's MJX program takes longer on a CPU than a dry run has
  run_physics=c  # the dry run checks the steps' plumbing; protocol-cartpole compiles MJX already
  mpq=(--steps 40 --eval-every 20 --eval-episodes 2 --episode-length 20 --seeds 1
       --particles 8 --horizon 4)
  ppo=(--ppo-steps 8000 --ppo-eval-every 4000 --eval-episodes 2 --episode-length 20 --seeds 1)
else
  # 30 + 100 + 2 x 90 + 240 + 60 s = 610 s: about 10 minutes
  DEVICES_S="${DEVICES_S:-30}"; TESTS_S="${TESTS_S:-100}"; BENCH_S="${BENCH_S:-90}"
  MPQ_S="${MPQ_S:-240}"; PPO_S="${PPO_S:-60}"
  tests=(-m "not slow" tests)
  bench=(--seeds 3 --scan-steps 50 --repeats 2)
  peg_physics=mjx
  run_physics=mjx
  mpq=()                                   # the default protocol: 100k steps, 3 seeds
  ppo=(--ppo-steps 2000000 --ppo-eval-every 40000)
fi

step() {  # step NAME LIMIT_S COMMAND...: runs it under its limit, logs it, records the outcome
  local name="$1" limit="$2"; shift 2
  local t0=$SECONDS
  echo "== $name (limit ${limit}s): $*"
  timeout --signal=TERM --kill-after=30 "$limit" "$@" > "$out/$name.log" 2>&1
  local code=$?
  local what="exit $code"
  [[ "$code" == "124" ]] && what="stopped at its ${limit}s limit"
  printf '%-18s %-28s %5ds  %s\n' "$name" "$what" "$((SECONDS - t0))" "$*" | tee -a "$summary"
}

step devices "$DEVICES_S" python -c "import jax; print(jax.__version__, jax.default_backend(), jax.devices())"
step tests "$TESTS_S" pytest -q -x "${tests[@]}"
step protocol-cartpole "$BENCH_S" python benchmarks/protocol.py --env cartpole --physics mjx \
  "${bench[@]}" --out "$out/protocol-cartpole-mjx.json"
step protocol-peg "$BENCH_S" python benchmarks/protocol.py --env peg --physics "$peg_physics" \
  "${bench[@]}" --out "$out/protocol-peg-$peg_physics.json"
step mpq-cartpole "$MPQ_S" python experiments/run.py --env cartpole --physics "$run_physics" \
  --methods mpq,mppi-true,mppi-biased "${mpq[@]}" --out "$out/cartpole" --no-progress
step ppo-cartpole "$PPO_S" python experiments/run.py --env cartpole --methods ppo "${ppo[@]}" \
  --out "$out/cartpole-ppo" --no-progress
echo "summary: $summary"
cat "$summary"
