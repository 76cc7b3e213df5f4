#!/usr/bin/env bash
# Issue 12: does BCQ-Lag's critic warm-up (Monte-Carlo returns-to-go before TD) make BEAR-Lag's
# cost estimate track the measured cost? BEAR-Lag on the bench's BallCircle-MultiVel DIAM weights
# (BCQ-Lag's multipliers stay at 0 there), the default (no warm-up) and 1,000 warm-up steps side
# by side, one thread each; then the report is rebuilt from the finished runs.
#   bash benchmarks/bear_lag_warmup_runs.sh [SEEDS...]   # default seed 0; about 15 min on 2 cores
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
SEEDS=("${@:-0}")
OUT=benchmarks/results/bear_lag_warmup.md
paths() { $PY benchmarks/bench_paths.py BallCircle-MultiVel DIAM table2; }
paths >/dev/null 2>&1 || ${DIAM:-.venv/bin/diam} bench table2 --task BallCircle-MultiVel --method DIAM --files
CAL=(benchmarks/lagrangian_calibration.py --algo bear-lag --cost-limit 20,20,20 --folder runs/calib_bear --plots benchmarks/results/lagrangian)
COLD=(--config ballmv-bear-diam=threads=1)
WARM=(--config ballmv-bear-diam-warm=critic_warmup_steps=1000,threads=1)
mkdir -p runs/calib_bear
# shellcheck disable=SC2046  # paths prints "--data PATH --weights PATH"
$PY "${CAL[@]}" $(paths) "${COLD[@]}" --seeds "${SEEDS[@]}" >runs/calib_bear/cold.log 2>&1 &
# shellcheck disable=SC2046
$PY "${CAL[@]}" $(paths) "${WARM[@]}" --seeds "${SEEDS[@]}" >runs/calib_bear/warm.log 2>&1 &
wait
# The runs are finished: this only reads them back, draws the plot and writes the table.
cp benchmarks/results/bear_lag_warmup_intro.md "$OUT"
# shellcheck disable=SC2046
$PY "${CAL[@]}" $(paths) "${COLD[@]}" "${WARM[@]}" --seeds "${SEEDS[@]}" --out "$OUT" >/dev/null
