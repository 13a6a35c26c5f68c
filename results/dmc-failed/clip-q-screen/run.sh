#!/bin/bash
# The dmc suite's MPQ(λ) (H = 8, b = -0.5, K = 60, λ on the 100k schedule cut at 20k:
# λF 0.87027) for 20k steps, seed 0, validated at 0 and 20k on the suite's 10 starts, with Q
# clipped to the buffer's target range (--clip-q): does it keep the three diverging tasks
# bounded, and what does it cost the swingup? Each finished run is copied to $R by hand.
cd /work/main && . .venv/bin/activate
common="--horizon 8 --steps 20000 --eval-every 20000 --eval-episodes 10 --seeds 1 --methods mpq --lambda-final 0.87027 --no-progress"
while read name flags; do
  R=results/dmc-failed/clip-q-screen  # landed (a folder, or NAME.md if it diverged)
  { [ -e $R/$name ] || [ -e $R/$name.md ]; } && continue
  python -P experiments/run.py $common $flags --out runs/clip-q-screen/$name > runs/clip-q-screen/$name.log 2>&1
  echo "$name rc=$? $(date +%H:%M)"
done <<'LIST'
balance-clipq --env playground:CartpoleBalance --clip-q
swingup-clipq --env playground:CartpoleSwingup --clip-q
reacher-easy-clipq --env playground:ReacherEasy --clip-q
balance-sparse-clipq --env playground:CartpoleBalanceSparse --clip-q
LIST
