#!/usr/bin/env bash
# Issue 12's learner ablations on the bench's own data: each RUN is [LEARNER/]WEIGHTS:NAME=key=value,...
# (a bench method's weights of TASK: DIAM, BCQ-Lag-Safe, BCQ-Lag for all data, ...; and a
# benchmarks/lagrangian_calibration.py config of LEARNER, ALGO where not named); the runs train
# JOBS at a time (default 2: one thread each on a 2-core machine), then the report is rebuilt from
# the finished runs: benchmarks/results/REPORT_intro.md, then each learner and weights' table and
# plots. Finished runs are kept in runs/calib_REPORT, so a rerun only redraws the report.
#   bash benchmarks/lagrangian_ablation.sh REPORT ALGO TASK "SEEDS" RUN [RUN...]
# The committed reports (each intro file says its command):
#   bash benchmarks/lagrangian_ablation.sh bear_lag_warmup bear-lag BallCircle-MultiVel 0 \
#     DIAM:ballmv-bear-diam=threads=1 DIAM:ballmv-bear-diam-warm=critic_warmup_steps=1000,threads=1
#   bash benchmarks/lagrangian_ablation.sh lagrangian_multivel_critic_all bcq-lag BallCircle-MultiVel "0 1 2" \
#     DIAM:ballmv-diam-all=critic_data=all,threads=1 Safe:ballmv-safe-all=critic_data=all,threads=1
# A clean clone first makes the bench's data and weights of TASK (`diam bench ... --files`).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
[ $# -ge 5 ] || { echo "usage: bash $0 REPORT ALGO TASK \"SEEDS\" WEIGHTS:NAME=key=value,... [...]" >&2; exit 2; }
REPORT=$1 ALGO=$2 TASK=$3
read -r -a SEEDS <<<"$4"
RUNS=("${@:5}")
OUT=benchmarks/results/$REPORT.md
INTRO=benchmarks/results/${REPORT}_intro.md
[ -f "$INTRO" ] || { echo "error: $INTRO is missing: the report starts with it (what is asked, the command)" >&2; exit 2; }
if [[ $TASK == *-MultiVel ]]; then EXPERIMENT=table2 LIMIT=20,20,20; else EXPERIMENT=table1 LIMIT=20; fi
FOLDER=${FOLDER:-runs/calib_$REPORT}
paths() { $PY benchmarks/bench_paths.py "$TASK" "$1" $EXPERIMENT; }
learner() { local head=${1%%:*}; [[ $head == */* ]] && echo "${head%%/*}" || echo "$ALGO"; }
weights() { local head=${1%%:*}; echo "${head#*/}"; }
for w in $(for run in "${RUNS[@]}"; do weights "$run"; done | sort -u); do
  paths "$w" >/dev/null 2>&1 || ${DIAM:-.venv/bin/diam} bench $EXPERIMENT --task "$TASK" --method "$w" --files
done
CAL=(benchmarks/lagrangian_calibration.py --cost-limit $LIMIT --folder "$FOLDER" --plots benchmarks/results/lagrangian --seeds "${SEEDS[@]}")
mkdir -p "$FOLDER"
for run in "${RUNS[@]}"; do
  while [ "$(jobs -rp | wc -l)" -ge "${JOBS:-2}" ]; do wait -n || true; done  # a failed run shows in its log
  config=${run#*:}
  # shellcheck disable=SC2046  # paths prints "--data PATH --weights PATH"
  $PY "${CAL[@]}" --algo "$(learner "$run")" $(paths "$(weights "$run")") --config "$config" >"$FOLDER/${config%%=*}.log" 2>&1 &
  echo "started ${config%%=*}: $(learner "$run") on $(weights "$run") weights (log $FOLDER/${config%%=*}.log)"
done
wait
# The runs are finished: these only read them back, draw the plots and write the tables, one per
# learner and weights in the order of the runs.
cp "$INTRO" "$OUT"
for group in $(for run in "${RUNS[@]}"; do echo "$(learner "$run")/$(weights "$run")"; done | awk '!seen[$0]++'); do
  configs=()
  for run in "${RUNS[@]}"; do [ "$(learner "$run")/$(weights "$run")" = "$group" ] && configs+=(--config "${run#*:}"); done
  # shellcheck disable=SC2046
  $PY "${CAL[@]}" --algo "${group%%/*}" $(paths "${group#*/}") "${configs[@]}" --out "$OUT" >/dev/null
done
echo "wrote $OUT"
