#!/bin/bash
# On the GPU machine, from the repo root, after ../shared/gpu/start.sh (copied to .gpu/):
#   bash benchmarks/device_train.sh RUN_DIR WAIT_S [train_solo args...]          # a new run in RUN_DIR
#   bash benchmarks/device_train.sh RUN_DIR WAIT_S --from DIR [train_solo args]  # continue DIR's compact.pt
# docs/results.md ("Running the schedule on a borrowed GPU") gives the whole procedure.
# Starts train_solo.py in the background unless it is already running (its PID in /tmp/train.pid), waits up to WAIT_S
# seconds (or until it exits), then copies the run's metrics, compact checkpoints and log tail to $OUT.
set -u
export PYTHONPATH=/tmp/site WARP_CACHE_PATH=/tmp/wcache PYTHONUNBUFFERED=1
run=$1; wait_s=$2; shift 2
if [ "${1:-}" = "--from" ]; then
  # continue a run carried in the repo (its compact checkpoint): train in a copy outside the synced working tree
  [ -d "$run" ] || cp -r "$2" "$run"
  shift 2
  set -- --resume "$run/checkpoints/compact.pt" "$@"
else
  set -- --run-dir "$run" "$@"
fi
if [ -f /tmp/train.pid ] && kill -0 "$(cat /tmp/train.pid)" 2>/dev/null; then
  echo "device_train.sh: training already running (pid $(cat /tmp/train.pid))"
else
  setsid nohup .gpu/wpy examples/train_solo.py "$@" > /tmp/train.log 2>&1 < /dev/null &
  echo $! > /tmp/train.pid
  echo "device_train.sh: started pid $(cat /tmp/train.pid): train_solo.py $*"
fi
copy_out() {  # what comes back even when the call is stopped at its limit
  mkdir -p "$OUT/run"
  for f in metrics.jsonl config.yaml checkpoints/compact.pt checkpoints/expert.pt; do
    [ -f "$run/$f" ] && cp "$run/$f" "$OUT/run/.tmp" && mv "$OUT/run/.tmp" "$OUT/run/$(basename $f)"
  done
  tail -c 30000 /tmp/train.log > "$OUT/train.log"
}
end=$((SECONDS + wait_s)); next=$((SECONDS + 60))
while [ $SECONDS -lt $end ] && kill -0 "$(cat /tmp/train.pid)" 2>/dev/null; do
  sleep 5
  [ $SECONDS -ge $next ] && { copy_out; next=$((SECONDS + 60)); }
done
kill -0 "$(cat /tmp/train.pid)" 2>/dev/null && echo "device_train.sh: still running" || echo "device_train.sh: training exited"
copy_out
nvidia-smi --query-gpu=name,memory.used --format=csv,noheader >> "$OUT/train.log"
python3 - "$run/metrics.jsonl" <<'PY'
import json, sys
try:
    recs = [json.loads(l) for l in open(sys.argv[1])]
except FileNotFoundError:
    sys.exit("no metrics yet")
for r in recs[:: max(1, len(recs) // 25)] + recs[-1:]:
    t = r.get("reward_terms") or {}
    print(r["iteration"], r["phase"], f"{r['env_steps_per_s']:.0f}/s", "succ", r["success_rate"], "dist",
          r["final_distance"] and round(r["final_distance"], 2), "lvl", r.get("terrain_level") and round(r["terrain_level"], 2),
          "ret", r["mean_return"] and {k: round(v, 1) for k, v in r["mean_return"].items()}, "std", round(r["action_std"], 2))
PY
