#!/usr/bin/env bash
# Evaluate policies on the nominal config and on the randomised distribution, the two
# perch-eval numbers models/README.md and docs/training.md quote per model.
# One line per policy:
#   <policy> nominal=<success_rate>/<mean_reward> randomised=<success_rate>/<mean_reward>
# nominal: 30 episodes from seed 1000 (random starts); randomised: 40 episodes from seed 2000,
# tether length 0.5-2x and weight mass 0.1-4x sampled uniformly per episode (the distribution
# the randomised models were trained on). "random" is perch-eval's seeded uniform actions.
#   scripts/eval_policies.sh random models/sacfd_AA-_chain_nominal_s0.zip models/sacfd_AA-_chain_randomised-anchored-finetune_s0.zip
set -euo pipefail
RAND=(--set training.randomise_tether=true --set "training.tether_scale_range=[0.5,2.0]"
      --set training.randomise_mass=true --set "training.mass_scale_range=[0.1,4.0]")
for p in "$@"; do
  nom=$(perch-eval --policy "$p" --episodes 30 --seed 1000 | tail -n 1) || { echo "eval_policies: perch-eval failed on $p" >&2; exit 1; }
  rnd=$(perch-eval --policy "$p" --episodes 40 --seed 2000 "${RAND[@]}" | tail -n 1) || { echo "eval_policies: perch-eval failed on $p" >&2; exit 1; }
  python -c 'import json,sys; f=lambda s: "%s/%.1f" % (json.loads(s)["success_rate"], json.loads(s)["mean_reward"]); print(sys.argv[1], "nominal=" + f(sys.argv[2]), "randomised=" + f(sys.argv[3]))' "$p" "$nom" "$rnd"
done
