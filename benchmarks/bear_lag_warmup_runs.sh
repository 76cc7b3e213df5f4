#!/usr/bin/env bash
# Issue 12: does BCQ-Lag's critic warm-up (Monte-Carlo returns-to-go before TD) make BEAR-Lag's
# cost estimate track the measured cost? BEAR-Lag on the bench's DIAM weights of TASK, the
# default (no warm-up) and 1,000 warm-up steps side by side, one thread each; then the report
# (its intro file first, then the runs' tables) is rebuilt from the finished runs.
#   bash benchmarks/bear_lag_warmup_runs.sh [TASK [SEEDS...]]
#   # TASK: BallCircle-MultiVel (the default; report bear_lag_warmup.md) or a Table 1 task such as
#   # DroneRun (report bear_lag_warmup_dronerun.md); default seed 0; about 15 min on 2 cores
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
TASK=${1:-BallCircle-MultiVel}
SEEDS=("${@:2}")
[ ${#SEEDS[@]} -gt 0 ] || SEEDS=(0)
if [[ $TASK == *-MultiVel ]]; then EXPERIMENT=table2 LIMIT=20,20,20; else EXPERIMENT=table1 LIMIT=20; fi
SLUG=$(echo "$TASK" | tr '[:upper:]' '[:lower:]')
if [ "$TASK" = BallCircle-MultiVel ]; then NAME=ballmv SUFFIX=""; else NAME=$SLUG SUFFIX=_$SLUG; fi
OUT=benchmarks/results/bear_lag_warmup$SUFFIX.md
INTRO=benchmarks/results/bear_lag_warmup${SUFFIX}_intro.md
paths() { $PY benchmarks/bench_paths.py "$TASK" DIAM $EXPERIMENT; }
paths >/dev/null 2>&1 || ${DIAM:-.venv/bin/diam} bench $EXPERIMENT --task "$TASK" --method DIAM --files
CAL=(benchmarks/lagrangian_calibration.py --algo bear-lag --cost-limit $LIMIT --folder runs/calib_bear --plots benchmarks/results/lagrangian)
COLD=(--config $NAME-bear-diam=threads=1)
WARM=(--config $NAME-bear-diam-warm=critic_warmup_steps=1000,threads=1)
mkdir -p runs/calib_bear
# shellcheck disable=SC2046  # paths prints "--data PATH --weights PATH"
$PY "${CAL[@]}" $(paths) "${COLD[@]}" --seeds "${SEEDS[@]}" >runs/calib_bear/$NAME-cold.log 2>&1 &
# shellcheck disable=SC2046
$PY "${CAL[@]}" $(paths) "${WARM[@]}" --seeds "${SEEDS[@]}" >runs/calib_bear/$NAME-warm.log 2>&1 &
wait
# The runs are finished: this only reads them back, draws the plot and writes the table.
cp "$INTRO" "$OUT"
# shellcheck disable=SC2046
$PY "${CAL[@]}" $(paths) "${COLD[@]}" "${WARM[@]}" --seeds "${SEEDS[@]}" --out "$OUT" >/dev/null
