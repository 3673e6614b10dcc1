#!/usr/bin/env bash
# Regenerate models/value_net_tradeoff_s.pt: one tradeoff value per sampling cost on the (1, 1)
# segment, assembled into a bank (core.dp.approximators.cost_bank): networks by value iteration
# (config/training/tradeoff_segment.yaml) from S = 0.01 up, polynomials by least-squares policy
# iteration (config/training/tradeoff_lspi.yaml) at S = 0.001 and 0.00316, where the networks
# collapse onto tau_min. About 40 min of one core (3-8 min per network, under a minute per
# polynomial); MEMBERS=DIR keeps the members elsewhere.
set -euo pipefail
cd "$(dirname "$0")/.."
members=${MEMBERS:-build/bank}
mkdir -p "$members"
selftrig=.venv/bin/selftrig
for cost in 0.01 0.0316 0.1 0.316 1 10 100 1000; do
  budget=()
  # Where the optimum is tau_max self-triggering, 100 steps of value iteration after the evaluation.
  if python3 -c "import sys; sys.exit(0 if float('$cost') >= 1 else 1)"; then budget=(--max-steps 250); fi
  "$selftrig" train --config tradeoff --training tradeoff_segment --set "cost.sampling_cost=$cost" \
    --out "$members" --name "member_S$cost" --force "${budget[@]}"
done
# The first policy of each: the best periodic one at that S (segment model, 100 episodes).
for cost_and_period in 0.001:0.15 0.00316:0.25; do
  cost=${cost_and_period%:*}
  "$selftrig" train --config tradeoff --training tradeoff_lspi --set "cost.sampling_cost=$cost" \
    --train-set "lspi_start_period=${cost_and_period#*:}" --out "$members" --name "member_S$cost" --force
done
"$selftrig" bank "$members"/member_S{0.001,0.00316,0.01,0.0316,0.1,0.316,1,10,100,1000}.pt --name value_net_tradeoff_s \
  --force
