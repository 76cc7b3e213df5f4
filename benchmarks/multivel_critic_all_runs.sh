#!/usr/bin/env bash
# Issue 12 / Table 2's first cause: BCQ-Lag with its cost critics trained on every transition
# (`critic_data=all`) on the bench's BallCircle-MultiVel data, DIAM and Safe weights, 3 seeds,
# the bench's train budget; the two weightings train side by side, one thread each, then the
# report (benchmarks/results/lagrangian_multivel_critic_all.md) is rebuilt from the finished runs.
#   bash benchmarks/multivel_critic_all_runs.sh   # about 40 min on a 2-core machine;
# a clean clone first makes the data and weights (diam bench table2 --task BallCircle-MultiVel).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=benchmarks/results/lagrangian_multivel_critic_all.md
paths() { $PY benchmarks/bench_paths.py BallCircle-MultiVel "$1" table2; }
paths DIAM >/dev/null 2>&1 || ${DIAM:-.venv/bin/diam} bench table2 --task BallCircle-MultiVel --method DIAM --method Safe --files
CAL=(benchmarks/lagrangian_calibration.py --cost-limit 20,20,20 --folder runs/calib_mv --plots benchmarks/results/lagrangian)
DIAM_RUNS=(--config ballmv-diam-all=critic_data=all,threads=1 --seeds 0 1 2)
SAFE_RUNS=(--config ballmv-safe-all=critic_data=all,threads=1 --seeds 0 1 2)
mkdir -p runs/calib_mv
# shellcheck disable=SC2046  # paths prints "--data PATH --weights PATH"
$PY "${CAL[@]}" $(paths DIAM) "${DIAM_RUNS[@]}" >runs/calib_mv/diam.log 2>&1 &
# shellcheck disable=SC2046
$PY "${CAL[@]}" $(paths Safe) "${SAFE_RUNS[@]}" >runs/calib_mv/safe.log 2>&1 &
wait
# The runs are finished: these only read them back, draw the plots and write the tables.
cp benchmarks/results/lagrangian_multivel_critic_all_intro.md "$OUT"
# shellcheck disable=SC2046
$PY "${CAL[@]}" $(paths DIAM) "${DIAM_RUNS[@]}" --out "$OUT" >/dev/null
# shellcheck disable=SC2046
$PY "${CAL[@]}" $(paths Safe) "${SAFE_RUNS[@]}" --out "$OUT" >/dev/null
