#!/bin/bash
# Issue 12's table in one call on the GPU machine, from the repo root, after .gpu/start.sh (docs/results.md gives the
# lease procedure; copy ../shared/bench/sim_ceiling.py to .gpu/ and carry it):
#   bash benchmarks/device_perf.sh [WORLDS...]          # default 1024 4096 8192
# Writes to $OUT (or ./perf_out): bench.json and bench.txt (bench_throughput.py: the env's ceiling, env.step,
# training, rollout / update seconds, GPU memory), ceiling.json (Newton's sim_ceiling.py, the same call),
# first_iteration.txt (seconds from process start to the end of one paper-preset iteration on the precompiled kernel
# cache; with COLD=1 also on an empty one, which compiles every module: 5+ minutes) and prof/ when PROFILE=1.
# BENCH_ARGS adds flags to bench_throughput.py (e.g. "--steps 20 --iterations 2" for a CPU check).
set -u
export PYTHONPATH=${PYTHONPATH:-/tmp/site} WARP_CACHE_PATH=${WARP_CACHE_PATH:-/tmp/wcache} PYTHONUNBUFFERED=1
out=${OUT:-perf_out}; mkdir -p "$out"
py=python3; [ -x .gpu/wpy ] && py=.gpu/wpy
worlds=("$@"); [ ${#worlds[@]} -gt 0 ] || worlds=(1024 4096 8192)
first_iteration() {  # $1: label, $2: kernel cache directory
  local t0=$SECONDS run; run=$(mktemp -d)
  WARP_CACHE_PATH=$2 $py examples/train_solo.py --preset paper --run-dir "$run" --env.num-envs "${worlds[0]}" \
    --schedule.expert-iterations 1 --schedule.warm-start-iterations 0 --schedule.diversity-iterations 0 \
    > "$out/first_iteration_$1.log" 2>&1
  echo "$1 kernel cache: $((SECONDS - t0)) s from process start to the end of one iteration (${worlds[0]} worlds)" \
    | tee -a "$out/first_iteration.txt"
  rm -rf "$run"
}
first_iteration precompiled "$WARP_CACHE_PATH"
prof=(); [ "${PROFILE:-0}" = 1 ] && prof=(--profile "$out/prof")
# shellcheck disable=SC2086
$py benchmarks/bench_throughput.py --worlds "${worlds[@]}" --out "$out/bench.json" "${prof[@]}" ${BENCH_ARGS:-} \
  2>&1 | tee "$out/bench.txt"
if [ -f .gpu/sim_ceiling.py ]; then
  $py .gpu/sim_ceiling.py --worlds "${worlds[@]}" --terrain mesh --contacts newton --out "$out/ceiling.json" \
    2>&1 | tail -n 5
else
  echo "device_perf.sh: .gpu/sim_ceiling.py not carried (cp ../shared/bench/sim_ceiling.py .gpu/): no Newton reference"
fi
command -v nvidia-smi > /dev/null && nvidia-smi --query-gpu=name,driver_version --format=csv,noheader >> "$out/bench.txt"
if [ "${COLD:-0}" = 1 ]; then
  cold=$(mktemp -d); first_iteration cold "$cold"; rm -rf "$cold"
fi
