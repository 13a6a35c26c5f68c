#!/bin/bash
# The dmc suite's reacher-easy MPQ(λ) (H = 8, b = -0.5, K = 60, λ on the 100k schedule:
# λF 0.95498 at 2k steps is the same κ) for its first 2000 steps, validated every 500 on one
# start, seed 0, and one change at a time; each finished run is copied to $R by hand.
cd /work/main && . .venv/bin/activate
common="--env playground:ReacherEasy --horizon 8 --steps 2000 --eval-every 500 --eval-episodes 1 --seeds 1 --methods mpq --lambda-final 0.95498 --no-progress"
while read name flags; do
  R=results/dmc-failed/reacher-easy-diagnosis  # landed (a folder, or NAME.md if it diverged)
  { [ -e $R/$name ] || [ -e $R/$name.md ]; } && continue
  python -P experiments/run.py $common $flags --out runs/reacher-diag/$name > runs/reacher-diag/$name.log 2>&1
  echo "$name rc=$? $(date +%H:%M)"
done <<'LIST'
suite
bias0 --bias 0
gamma0.9 --discount 0.9
LIST
