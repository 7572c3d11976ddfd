#!/usr/bin/env bash
# Can a TD3 expert learn each task? Trains one through the real pipeline (`cemd expert`: embedded
# router, one actor, the learner on the environment's reward) and prints the deterministic
# evaluation return at every evaluation point, from the run's metrics.csv.
# Usage: bench/td3_smoke.sh [STEPS [TASK...]]   (build with cargo build --release -p cemd first;
#   CARGO_TARGET_DIR is honoured; runs go to ${SMOKE_DIR:-/tmp/cemd-td3-smoke}/<task>.)
set -euo pipefail
STEPS="${1:-20000}"
shift || true
TASKS=("${@:-hopper walker2d halfcheetah ant humanoid}")
BIN="${CARGO_TARGET_DIR:-target}/release/cemd"
OUT="${SMOKE_DIR:-/tmp/cemd-td3-smoke}"
PORT="${SMOKE_PORT:-17611}"
echo "# $(date -u +%FT%TZ) $(nproc) cpus, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs); load: $(cut -d' ' -f1-3 /proc/loadavg)"
mkdir -p "$OUT"
for task in ${TASKS[*]}; do
  dir="$OUT/$task"
  rm -rf "$dir"
  # Evaluate every STEPS/8 env steps (5 episodes); the first comes 1.5k updates after 1k random steps.
  cat > "$OUT/$task.toml" <<EOF
env = "$task"
seed = 0
actors = 1
total_env_steps = $STEPS
eval_every = $((STEPS / 8))
eval_episodes = 5
[learner]
reward_source = "env"
variant = "cemd1"
EOF
  start=$(date +%s)
  CEMD_NO_PROGRESS=1 "$BIN" expert --config "$OUT/$task.toml" --run "smoke-$task" --run-dir "$dir" \
    --port "$PORT" --episodes 1 --out "$dir/demo.npz" > "$dir.log" 2>&1
  python3 - "$dir/metrics.csv" "$task" "$(( $(date +%s) - start ))" <<'EOF'
import csv, sys
rows = [r for r in csv.DictReader(open(sys.argv[1])) if r.get("eval_return")]
points = "  ".join(f"{int(float(r['env_steps']))}: {float(r['eval_return']):.1f}" for r in rows)
print(f"{sys.argv[2]:<12} eval return at env steps  {points}   ({sys.argv[3]} s)")
EOF
done
echo "# load after: $(cut -d' ' -f1-3 /proc/loadavg)"
