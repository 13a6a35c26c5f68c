#!/bin/bash
# The dmc suite's cartpole-balance MPQ(λ) (H = 8, b = -0.5, K = 60, λ on the 100k schedule:
# λF 0.95498 at 2k steps is the same κ) for its first 2000 steps, validated every 500 on one
# start, seed 0, and one change at a time; each finished run is copied to $R by hand.
cd /work/main && . .venv/bin/activate
common="--env playground:CartpoleBalance --horizon 8 --steps 2000 --eval-every 500 --eval-episodes 1 --seeds 1 --methods mpq --lambda-final 0.95498 --no-progress"
while read name flags; do
  R=results/dmc-failed/cartpole-balance-diagnosis  # landed (a folder, or NAME.md if it diverged)
  { [ -e $R/$name ] || [ -e $R/$name.md ]; } && continue
  python -P experiments/run.py $common $flags --out runs/balance-diag/$name > runs/balance-diag/$name.log 2>&1
  echo "$name rc=$? $(date +%H:%M)"
done <<'LIST'
suite
beta1 --temperature 1.0
normobs --normalize-obs
ensemble5 --ensemble 5
lr3e-4 --lr 3e-4
adaptive --lambda-rule adaptive
h16 --horizon 16
bias0 --bias 0
gamma0.9 --discount 0.9
pessimistic2 --ensemble 2 --pessimistic-q
pessimistic5 --ensemble 5 --pessimistic-q
clipq --clip-q
LIST
