#!/usr/bin/env bash
# Learner speed: cemd-learner bench against the PyTorch reference, same shapes, same session.
# Usage: bench/learner_vs_torch.sh [UPDATES [TORCH_UPDATES]]   (needs `pip install torch`; build with
#   cargo build --release -p cemd-learner first; CARGO_TARGET_DIR is honoured.)
set -euo pipefail
UPDATES="${1:-2000}"
TORCH_UPDATES="${2:-$UPDATES}"
BIN="${CARGO_TARGET_DIR:-target}/release/cemd-learner"
unset OPENBLAS_CORETYPE OPENBLAS_L2_SIZE
echo "# $(date -u +%FT%TZ) $(nproc) cpus, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs); load: $(cut -d' ' -f1-3 /proc/loadavg)"
for shape in "15 3" "44 17"; do
  set -- $shape
  for threads in 1 2; do
    for variant in cemd4 cemd1; do
      "$BIN" bench --obs "$1" --act "$2" --threads "$threads" --updates "$UPDATES" --variant "$variant"
      tv=$([ "$variant" = cemd1 ] && echo td3 || echo cemd4)
      python3 bench/torch_td3.py --obs "$1" --act "$2" --threads "$threads" --updates "$TORCH_UPDATES" --variant "$tv" 2>/dev/null
    done
  done
done
echo "# load after: $(cut -d' ' -f1-3 /proc/loadavg)"
