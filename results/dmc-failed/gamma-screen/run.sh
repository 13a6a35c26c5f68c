#!/bin/bash
# The dmc suite's MPQ(λ) (H = 8, b = -0.5, K = 60, λ on the 100k schedule cut at 20k:
# λF 0.87027) for 20k steps, seed 0, validated at 0 and 20k on the suite's 10 starts, with
# γ = 0.9 instead of 0.99: does the discount that keeps cartpole balance's value bounded cost
# the swingup what it learns?
cd /work/main && . .venv/bin/activate
common="--horizon 8 --steps 20000 --eval-every 20000 --eval-episodes 10 --seeds 1 --methods mpq --lambda-final 0.87027 --no-progress"
while read name flags; do
  python -P experiments/run.py $common $flags --out runs/gamma-screen/$name > runs/gamma-screen/$name.log 2>&1
  echo "$name rc=$? $(date +%H:%M)"
done <<'LIST'
balance-g0.9 --env playground:CartpoleBalance --discount 0.9
swingup-g0.9 --env playground:CartpoleSwingup --discount 0.9
LIST
