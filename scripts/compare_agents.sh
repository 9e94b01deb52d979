#!/usr/bin/env bash
# The paper's four-agent comparison at an equal budget: SAC, SACfD [A], SACfD [A, A-], SACfD [A, A-, F],
# two runs at a time (one per core). Outputs under $OUT (default runs/compare_chain/, git-ignored); the curves:
#   python -m sim_px4_bridge.training.plots curves runs/compare_chain/sac_s0 runs/compare_chain/sacfd_A_s0 \
#          runs/compare_chain/sacfd_AA-_s0 runs/compare_chain/sacfd_AA-F_s0
# Usage: scripts/compare_agents.sh [TIMESTEPS (default 20000)] [more perch-train options, e.g. --set K=V]
#   SEEDS="0 1 2" AGENTS="sac sacfd_AA-" OUT=runs/compare_box scripts/compare_agents.sh 20000 --set ...
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
export OMP_NUM_THREADS=1
steps=${1:-20000}
shift || true
out=${OUT:-runs/compare_chain}
mkdir -p "$out"
run() {
  local agent=$1 seed=$2
  shift 2
  perch-train --agent "$agent" --seed "$seed" --timesteps "$steps" --train-freq 1 --pretrain-steps 2000 \
    --learning-starts 1000 --eval-freq 2500 --eval-episodes 10 --checkpoint-freq 1000000 --no-progress \
    --out "$out/${agent}_s$seed" "$@" > "$out/${agent}_s$seed.log" 2>&1
}
n=0
for seed in ${SEEDS:-0}; do
  for agent in ${AGENTS:-sac sacfd_A sacfd_AA- sacfd_AA-F}; do
    run "$agent" "$seed" "$@" &
    n=$((n + 1))
    if [ $((n % 2)) -eq 0 ]; then wait; fi
  done
done
wait
