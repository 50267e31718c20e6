#!/usr/bin/env bash
# Regenerate everything under results/ from the committed code, in order
# (the Monte Carlo studies read the tuned gains). Wall times go to results/regenerate.log.
# Set SKIP_BENCHMARK=1 to leave results/benchmark.json as it is (the benchmark alone takes ~10 min),
# SKIP_MILLION=1 to leave results/monte_carlo/n1000000 as it is (~18 min of two cores alone),
# SKIP_IDENTIFY=1 to leave results/identify as it is (three tuning runs, ~6 min),
# SKIP_RACE=1 to leave results/race as it is (~75 min with the dimension study; its wall times mean something only on an idle machine).
set -euo pipefail
cd "$(dirname "$0")/.."
log=results/regenerate.log
mkdir -p results
: > "$log"
run() {
  local t0=$SECONDS
  echo "== $*" | tee -a "$log"
  "$@" 2>&1 | { grep -v "it/s\]$" || true; } | tail -n 25 | tee -a "$log"
  echo "-- wall $((SECONDS - t0)) s (load: $(cut -d' ' -f1-3 /proc/loadavg))" | tee -a "$log"
}
run python -m experiments.paper
run python -m tuning.optimize --case tracking --no-progress
run python -m tuning.search --run results/tuning/tracking --no-progress
run python -m tuning.optimize --case tracking --v-max 24 --no-progress
run python -m tuning.optimize --case regulation --no-progress
run python -m experiments.monte_carlo --no-progress
run python -m experiments.monte_carlo --case regulation --out results/monte_carlo/regulation --no-progress
run python -m experiments.monte_carlo --n 100000 --chunk 4096 --out results/monte_carlo/n100000 --no-progress
# Scale: one million samples of the paper's gains at the 10 s horizon, in bounded memory.
if [ -z "${SKIP_MILLION:-}" ]; then
  run python -m experiments.monte_carlo --n 1000000 --chunk 8192 --gains paper --sens-n 0 --no-plots \
    --out results/monte_carlo/n1000000 --no-progress
fi
# Tuning for a real rig: the Quanser 2-DOF Helicopter's limits, encoders and 1 kHz loop.
run python -m tuning.optimize --rig quanser_2dof --case rig-tracking --no-progress
run python -m tuning.optimize --rig quanser_2dof --case rig-regulation --no-progress
# The rig study reads the rig tuner's gains (results/rig/quanser_2dof/<case>/gains.json): after it.
run python -m experiments.rig --no-progress
run python -m experiments.rig --benchmark
run python -m experiments.rig.energy --out results/rig/quanser_2dof --no-progress
# The tuned rig gains over the chattering budget (five tuner runs), and every controller in
# plants with a rotor lag and Coulomb friction that the model leaves out, beside the gains
# of robust and D-tuned runs (docs/rigs.md, "Off the model").
run python -m experiments.rig.pareto
R=results/rig/quanser_2dof
offmodel_gains=()
# The variants are the gradient tuner's own answers (--polish none): what training over
# lagged, frictional or spread plants, or tuning D, does without the dominance polish.
for spec in "robust:--lag-range 0,0.1 --coulomb aero --param-spread 0.1 --polish none" \
    "tune_D:--tune-D --polish none" \
    "robust_D:--tune-D --lag-range 0,0.1 --coulomb aero --polish none" \
    "robust_spread_D:--tune-D --lag-range 0,0.1 --coulomb aero --param-spread 0.1 --polish none" \
    "tune_D_ms05:--tune-D --metric-start 0.5 --polish none"; do
  name=${spec%%:*}
  # shellcheck disable=SC2086  # the flags are words
  run python -m tuning.optimize --rig quanser_2dof --case rig-tracking ${spec#*:} \
    --out "$R/$name/rig-tracking" --no-progress
  offmodel_gains+=(--gains "$name=$R/$name/rig-tracking/gains.json")
done
run python -m experiments.rig.offmodel "${offmodel_gains[@]}"
# Can any gains dominate the paper's? CMA-ES on the worst ratio to the paper gains' numbers,
# on the nominal rig, then from its best point with the lagged plants too; the last gains
# beside the paper's in the off-model plants and the Monte Carlo (docs/rigs.md, "Dominance").
run python -m experiments.rig.dominance --start "$R/rig-tracking/gains.json" \
  --start "$R/tune_D_ms05/rig-tracking/gains.json" --out "$R/dominance" --no-progress
run python -m experiments.rig.dominance --start "$R/dominance/dominance_gains.json" \
  --offmodel 0.05 0.1 --sigma0 0.15 --search-n 16 --out "$R/dominance/offmodel" --no-progress
run python -m experiments.rig.offmodel --gains "minimax=$R/dominance/offmodel/dominance_gains.json" \
  --out "$R/dominance/offmodel"
# The same search with the lagged plants, longer (150 generations from its best point).
run python -m experiments.rig.dominance --start "$R/dominance/offmodel/dominance_gains.json" \
  --offmodel 0.05 0.1 --sigma0 0.1 --search-n 16 --generations 150 \
  --out "$R/dominance/offmodel_long" --no-progress
# The family widened by a voltage filter of the TSC (a lead-lag per channel, searched with the
# gains), from that point and the paper's; its best beside the paper's off the model.
run python -m experiments.rig.dominance --start "$R/dominance/offmodel_long/dominance_gains.json" \
  --offmodel 0.05 0.1 --filter --sigma0 0.2 --search-n 16 --generations 300 \
  --out "$R/dominance/filter" --no-progress
run python -m experiments.rig.offmodel --gains "filtered=$R/dominance/filter/dominance_gains.json" \
  --lags 0.05,0.1,0.15,0.2 --out "$R/dominance/filter"
# Identify a rig from closed-loop logs, tune on it, validate on the true rig.
if [ -z "${SKIP_IDENTIFY:-}" ]; then
  run python -m experiments.identify
fi
# The Quanser Aero plant fitted to the published logs (read from ../shared, never committed).
if python -c "import sys; from heli_jax.identify import aero_data; sys.exit(aero_data.find() is None)"; then
  run python -m tuning.identify_aero --out results/rig/quanser_aero
  # A re-identification from one closed-loop log alone, starting from a plant of the open loop alone.
  re=results/rig/quanser_aero/reidentify
  run python -m tuning.identify_aero --data open_loop --validate nominal_pd --validate nominal_pid \
    --out $re/open_loop_only || true   # exit 3: a stage spent its budget (the files say so)
  run python -m tuning.identify_aero --data nominal_pd --validate nominal_pid \
    --start $re/open_loop_only/identified_plant.toml --out $re/pd_only || true
  run python -m tuning.identify_aero --data nominal_pid --validate nominal_pd \
    --start $re/open_loop_only/identified_plant.toml --out $re/pid_only || true
  # A changed rig (added mass, yaw brake), synthetic logs under the logged PD and PID laws,
  # re-identified from one log alone from the nominal plant (docs/aero.md).
  run python -m experiments.rig.aero_changed --out results/rig/quanser_aero/changed
else
  python -c "from heli_jax.identify import aero_data; print('skipping the Aero fit:', aero_data.where_to_get())" | tee -a "$log"
fi
# The Aero's tuned gains (one set): Adam on plants of the lag Monte Carlo's spread, under a
# chattering budget of 800 V/s RMS dV/dt per channel (docs/aero_lag.md); then the three
# controllers beside the rig's logged PD and PID runs (those rows need the logs; without
# them, a note), and the Monte Carlo of every gain set (~12 min in all).
aero=results/rig/quanser_aero
run python -m experiments.rig.aero_lag_tune --chatter-budget 800 --out $aero/tuned_gains.json --no-progress
run python -m experiments.rig.aero
run python -m experiments.rig.aero_lag --lqr-i --no-progress
run python -m experiments.rig.aero_lag --lag-range 0.1 0.35 --name aero_lag_wide --no-progress
run python -m experiments.rig.aero_lag --gains hand "hand, fast observer" --tau-c-identified \
  --tuned --name aero_lag_identified_tau --no-progress
# The chattering budget's front: the same tune at other budgets, each in the Monte Carlo (~8 min).
for b in 500 600 700 900; do
  run python -m experiments.rig.aero_lag_tune --chatter-budget $b --out $aero/front/budget_$b.json --no-progress
done
run python -m experiments.rig.aero_lag --plain --gains hand "aero-step hand" --name aero_lag_front --tuned \
  $aero/front/budget_500.json $aero/front/budget_600.json $aero/front/budget_700.json \
  $aero/tuned_gains.json $aero/front/budget_900.json --no-progress
# The tuners against each other at equal compute: LM, Adam, CMA-ES, random search.
if [ -z "${SKIP_RACE:-}" ]; then
  # Every method's process cold, then warm, in a compilation cache of its own (~31 min).
  run python -m experiments.race --budget 30 --eval-interval 6 --no-progress
  # The same race as the tuned dimension grows: T scheduled over pitch on K knots (~25 min),
  # each command in a compilation cache that starts empty, as the race's cold pass.
  XDG_CACHE_HOME="$(mktemp -d)" run nice -n 5 python -m experiments.race.dimension --knots 1,4,16 \
    --seeds 3 --budget 60 --out results/race/dimension --no-progress
  # n = 68 again with 2.5x the budget (~20 min).
  XDG_CACHE_HOME="$(mktemp -d)" run nice -n 5 python -m experiments.race.dimension --knots 16 \
    --seeds 3 --budget 150 --out results/race/dimension_long --no-progress
fi
if [ -z "${SKIP_BENCHMARK:-}" ]; then
  run python -m experiments.benchmark
fi
