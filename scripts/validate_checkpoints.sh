#!/usr/bin/env bash
# Validate every checkpoint of training runs on the randomised distribution, for choosing a
# randomised agent before it is swept. Prints one line per checkpoint:
#   <run>/<checkpoint> success_rate mean_reward
# The validation distribution is log-uniform tether 0.5-2x and mass 0.1-4x (as many light and
# short cases as heavy and long ones), EPISODES episodes from seed SEED (3000: not the seeds the
# reported perch-eval, 2000, or the sweep use).
# SETS adds --set arguments the runs were trained with (perch-eval applies only a run's recorded
# [sim] values itself):
#   scripts/validate_checkpoints.sh runs/anchored_randomised_s0 runs/anchored_randomised_s1
#   SETS="--set training.max_steps=80" scripts/validate_checkpoints.sh runs/long_episodes
set -euo pipefail
EPISODES=${EPISODES:-40}
SEED=${SEED:-3000}
for run in "$@"; do
  for ck in "$run"/checkpoints/*.zip "$run"/best_success_model.zip; do
    [ -f "$ck" ] || continue
    line=$(perch-eval --policy "$ck" --episodes "$EPISODES" --seed "$SEED" \
      --set training.randomise_tether=true --set "training.tether_scale_range=[0.5,2.0]" \
      --set training.randomise_mass=true --set "training.mass_scale_range=[0.1,4.0]" \
      --set training.scale_sampling=log_uniform ${SETS:-} 2>/dev/null | tail -n 1)
    python -c 'import json,sys; r=json.loads(sys.argv[2]); print(sys.argv[1], r["success_rate"], round(r["mean_reward"],1))' "$ck" "$line"
  done
done
