#!/bin/bash
# The one-hour soak of BENCHMARKS.md ("Faults: a one-hour soak"): 4 actors, hopper, CEMD-4, every
# process's RSS every 10 s into RUN_DIR/rss.csv, stopped by Ctrl-C (SIGINT) after SECONDS.
#   bench/soak/soak.sh [RUN_DIR] [SECONDS]      # from the repository root, after a release build
# then: python3 bench/rss_summary.py RUN_DIR
# A 50k replay (not 1M) so that it fills early in the hour; a quarter of an update per env step so
# that it fills at this machine's pace beside other runs (nice 5).
run_dir=${1:-runs/soak}
seconds=${2:-3600}
CEMD_NO_PROGRESS=1 nice -n 5 target/release/cemd up --env hopper --variant cemd4 --actors 4 \
  --demos experts/hopper/demos.npz --steps 5000000 --port 7950 --run-dir "$run_dir" \
  --set rss_every_s=10 --set learner.replay_capacity=50000 --set rate.updates_per_insert=0.25 &
pid=$!
sleep "$seconds"
kill -INT $pid
wait $pid
