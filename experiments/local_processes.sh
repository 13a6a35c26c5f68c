#!/usr/bin/env bash
# Runs one run.py / figures.py command as N cooperating processes on this machine (JAX's
# multi-controller runtime, experiments/harness/cluster.py): the trajectories (grid points x
# seeds) are split over every process's devices; process 0 writes the results. With GPUS=1,
# process i sees only GPU i (one process per GPU: the multi-GPU node layout).
#
#   N=2 bash experiments/local_processes.sh python experiments/figures.py decay-h32 --no-ppo --out runs/x
#   N=8 GPUS=1 bash experiments/local_processes.sh python experiments/figures.py --resume runs/x
#
# On a SLURM cluster use srun instead (JAX reads the job's layout itself):
#   srun -N 4 -n 4 python experiments/figures.py decay-h64 --no-ppo --out /shared/runs/x
# Every process prints its own errors; if one dies the others stop with one line each.
set -euo pipefail
n="${N:?set N, the number of processes}"
port="${PORT:-$((20000 + RANDOM % 20000))}"
pids=()
trap 'kill -TERM "${pids[@]}" 2>/dev/null || true' INT TERM
for ((i = 0; i < n; i++)); do
  if [[ "${GPUS:-0}" == "1" ]]; then
    CUDA_VISIBLE_DEVICES="$i" "$@" --coordinator "localhost:$port" --num-processes "$n" --process-id "$i" &
  else
    "$@" --coordinator "localhost:$port" --num-processes "$n" --process-id "$i" &
  fi
  pids+=($!)
done
rc=0
for p in "${pids[@]}"; do wait "$p" || rc=$?; done
exit "$rc"
