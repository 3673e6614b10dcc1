#!/usr/bin/env bash
# Regenerate models/value_net_tradeoff_s.pt: one tradeoff value per sampling cost on the (1, 1)
# segment, assembled into a bank (core.dp.approximators.cost_bank): polynomials by least-squares
# policy iteration (config/training/tradeoff_lspi.yaml) from S = 0.001 to 0.316, where they are
# level with the grid optimum near the loop and better than networks far from it; networks by
# value iteration (config/training/tradeoff_segment.yaml) from S = 1 up, where the optimum is
# tau_max self-triggering and LSPI's far field is worse (README, "One artifact for every S").
# Then a far field: at each S the grid optimum of the segment model (25 x 25 x 24 over 4 m), which
# decides wherever the state is outside the member's near region (0.5 m / 1.6 rad, within the box
# the member was trained on; README, "Far from the loop").
# About 7 min of one core on a quiet machine (401 s: under 1 min per network, 4-9 s per polynomial,
# 5-25 s per grid), about twice that beside other jobs;
# MEMBERS=DIR keeps the members elsewhere.
set -euo pipefail
cd "$(dirname "$0")/.."
members=${MEMBERS:-build/bank}
mkdir -p "$members"
selftrig=.venv/bin/selftrig
# Per S: the first policy (periodic, about the best period at that S on the segment model) and
# the two sampling boxes: half of the states within the first half-width (m and rad), half within
# the second in position and, from S = 0.01 up, 1.6 rad in heading (with 0.8 rad the S = 0.01
# member was 22% above the optimum from a heading error of 1.5 rad, with 1.6 level with it;
# wider position boxes cost the near field). Where the loop lives at that S, wider as the
# intervals grow.
for member in 0.001:0.15:0.15:0.6:0.6 0.00316:0.25:0.15:0.6:0.6 0.01:0.4:0.3:0.8:1.6 \
              0.0316:0.6:0.4:0.9:1.6 0.1:0.8:0.5:1.0:1.6 0.316:0.83:0.5:1.0:1.6; do
  IFS=: read -r cost period near wide wide_heading <<< "$member"
  "$selftrig" train --config tradeoff --training tradeoff_lspi --set "cost.sampling_cost=$cost" \
    --train-set "lspi_start_period=$period" \
    --train-set "sampling_boxes=[[0.5,$near,$near],[0.5,$wide,$wide_heading]]" \
    --out "$members" --name "member_S$cost" --force
done
# Where the optimum is tau_max self-triggering, 100 steps of value iteration after the evaluation.
for cost in 1 10 100 1000; do
  "$selftrig" train --config tradeoff --training tradeoff_segment --set "cost.sampling_cost=$cost" \
    --out "$members" --name "member_S$cost" --force --max-steps 250
done
"$selftrig" bank "$members"/member_S{0.001,0.00316,0.01,0.0316,0.1,0.316,1,10,100,1000}.pt --name value_net_tradeoff_s \
  --far-field-grid 25,25,24 --near-region 0.5,1.6 --force
