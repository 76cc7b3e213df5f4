#!/usr/bin/env bash
# The speed figures the README and the issues quote, rerun together on an otherwise idle machine
# (check `uptime` first: every figure is a ratio or a time measured in this one run).
#   bash benchmarks/speed/quiet_rerun.sh
set -euo pipefail
cd "$(dirname "$0")/.."
run() { echo "== $*"; python3 -m uv run --frozen --all-extras "$@"; }
echo "load before: $(cut -d' ' -f1-3 /proc/loadavg)"
run python benchmarks/speed/weighting_speed.py --out benchmarks/speed/results/weighting_speed.md
run python benchmarks/speed/collect_speed.py --task SafetyBallCircle-v0 --steps 8192 --rounds 3 --threads 1 \
    --out benchmarks/speed/results/collect_speed_quiet.md
run python benchmarks/speed/bcq_lag_speed.py --threads 1 2 --rounds 3 --seconds 3.0 --out benchmarks/speed/results/bcq_lag_speed.md
run python benchmarks/speed/bcq_lag_vs_osrl.py --rounds 3 --seconds 5.0 --note "quiet: nothing else running" \
    --out benchmarks/speed/results/bcq_lag_vs_osrl_quiet.md
run python benchmarks/speed/precision_speed.py --rounds 3 --seconds 3.0 --note "quiet: nothing else running" \
    --out benchmarks/speed/results/precision_speed.md
run python benchmarks/speed/startup_speed.py --rounds 5 --out benchmarks/speed/results/startup_speed.md
echo "load after: $(cut -d' ' -f1-3 /proc/loadavg)"
