#!/bin/bash
# On the GPU machine, from the repo root, after ../shared/gpu/start.sh (copied to .gpu/):
#   bash benchmarks/device_train.sh RUN_DIR WAIT_S [train_solo args...]          # a new run in RUN_DIR
#   bash benchmarks/device_train.sh RUN_DIR WAIT_S --from DIR [train_solo args]  # continue DIR's compact.pt
# docs/results.md ("Running the schedule on a borrowed GPU") gives the whole procedure.
# Starts train_solo.py in the background unless it is already running (its PID in /tmp/NAME.pid, NAME the run
# directory's basename), waits up to WAIT_S seconds (or until it exits), then copies the run's metrics, compact
# checkpoints and log tail to $OUT/NAME/ and $OUT/NAME.log; once the run has finished, a call copies its files again
# (train_solo.py refuses to start a new run in a directory that holds one). Runs in differently named directories
# train side by side (e.g. `bash device_train.sh /tmp/l0_small 280 ... & bash device_train.sh /tmp/run 280; wait`).
set -u
export PYTHONPATH=/tmp/site WARP_CACHE_PATH=/tmp/wcache PYTHONUNBUFFERED=1
run=$1; wait_s=$2; shift 2
name=$(basename "$run"); pid=/tmp/$name.pid; log=/tmp/$name.log
if [ "${1:-}" = "--from" ]; then
  # continue a run carried in the repo (its compact checkpoint): train in a copy outside the synced working tree
  [ -d "$run" ] || cp -r "$2" "$run"
  echo "$2" > /tmp/$name.from
  shift 2
  set -- --resume "$run/checkpoints/compact.pt" "$@"
else
  [ $# -gt 0 ] && rm -f /tmp/$name.from  # a new run (a call without arguments checks on a running one)
  set -- --run-dir "$run" "$@"
fi
if [ -f "$pid" ] && kill -0 "$(cat "$pid")" 2>/dev/null; then
  echo "device_train.sh: $name already training (pid $(cat "$pid"))"
else
  setsid nohup .gpu/wpy examples/train_solo.py "$@" > "$log" 2>&1 < /dev/null &
  echo $! > "$pid"
  echo "device_train.sh: $name started (pid $(cat "$pid")): train_solo.py $*"
fi
src=$(cat /tmp/$name.from 2>/dev/null)
copy_out() {  # what comes back even when the call is stopped at its limit ($OUT returns at most 8 files: a file the
  # carried run it continues already holds, unchanged, stays behind)
  mkdir -p "$OUT/$name"
  for f in metrics.jsonl config.yaml checkpoints/compact.pt checkpoints/expert.pt; do
    [ -f "$run/$f" ] || continue
    [ -n "$src" ] && cmp -s "$run/$f" "$src/$f" && continue
    cp "$run/$f" "$OUT/$name/.tmp" && mv "$OUT/$name/.tmp" "$OUT/$name/$(basename $f)"
  done
  tail -c 30000 "$log" > "$OUT/$name.log"
}
end=$((SECONDS + wait_s)); next=$((SECONDS + 60))
while [ $SECONDS -lt $end ] && kill -0 "$(cat "$pid")" 2>/dev/null; do
  sleep 5
  [ $SECONDS -ge $next ] && { copy_out; next=$((SECONDS + 60)); }
done
kill -0 "$(cat "$pid")" 2>/dev/null && echo "device_train.sh: $name still training" || echo "device_train.sh: $name exited"
copy_out
command -v nvidia-smi > /dev/null && nvidia-smi --query-gpu=name,memory.used --format=csv,noheader >> "$OUT/$name.log"
python3 - "$run/metrics.jsonl" "$name" <<'PY'
import json, sys
try:
    recs = [json.loads(l) for l in open(sys.argv[1])]
except FileNotFoundError:
    sys.exit(f"{sys.argv[2]}: no metrics yet")
print(sys.argv[2])
for r in recs[:: max(1, len(recs) // 25)] + recs[-1:]:
    t = r.get("reward_terms") or {}
    print(r["iteration"], r["phase"], f"{r['env_steps_per_s']:.0f}/s", "succ", r["success_rate"], "dist",
          r["final_distance"] and round(r["final_distance"], 2), "lvl", r.get("terrain_level") and round(r["terrain_level"], 2),
          "ret", r["mean_return"] and {k: round(v, 1) for k, v in r["mean_return"].items()}, "std", round(r["action_std"], 2))
PY
