#!/usr/bin/env bash
# Issue 3's four-agent comparison at an equal budget: SAC, SACfD [A], SACfD [A, A-], SACfD [A, A-, F],
# seed 0, two at a time (one per core). Outputs under runs/compare_chain/ (git-ignored); the curves:
#   python -m sim_px4_bridge.training.plots curves runs/compare_chain/sac_s0 runs/compare_chain/sacfd_A_s0 \
#          runs/compare_chain/sacfd_AA-_s0 runs/compare_chain/sacfd_AA-F_s0
# Usage: scripts/compare_agents.sh [TIMESTEPS (default 20000)]
set -euo pipefail
cd "$(dirname "$0")/.."
. .venv/bin/activate
export OMP_NUM_THREADS=1
steps=${1:-20000}
out=runs/compare_chain
mkdir -p "$out"
run() {
  perch-train --agent "$1" --seed 0 --timesteps "$steps" --train-freq 1 --pretrain-steps 2000 \
    --learning-starts 1000 --eval-freq 2500 --eval-episodes 10 --checkpoint-freq 1000000 --no-progress \
    --out "$out/$1_s0" > "$out/$1_s0.log" 2>&1
}
run sac & run sacfd_A & wait
run sacfd_AA- & run sacfd_AA-F & wait
