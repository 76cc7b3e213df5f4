#!/usr/bin/env bash
# Every run behind benchmarks/results/lagrangian_calibration.md (issue 12), in the order they were
# made; finished runs are skipped, so rerunning only rebuilds the report and its plots.
#   bash benchmarks/lagrangian_calibration_runs.sh        # hours from a clean clone (about 6 min per run, 1 core)
set -euo pipefail
cd "$(dirname "$0")/.."
py() { python3 -m uv run --frozen --all-extras "$@"; }
OUT=benchmarks/results/lagrangian_calibration.md
CAL="benchmarks/lagrangian_calibration.py --folder runs/calib --plots benchmarks/results/lagrangian --out $OUT"
mkdir -p runs/calib benchmarks/results/lagrangian
cp benchmarks/results/lagrangian_calibration_intro.md "$OUT"

# Data: 2 x 100k (the early runs) and 2 x 200k steps of the collect recipe; DIAM and Safe weights.
py benchmarks/task_datasets.py --tasks BallCircle --folder runs/task_datasets
D=runs/task_datasets/BallCircle/merged.h5
[ -f runs/calib/ball200k_diam.h5 ] || py diam weigh $D --method diam --cost-limit 20 --out runs/calib/ball200k_diam.h5
[ -f runs/calib/ball200k_safe.h5 ] || py diam weigh $D --method safe --cost-limit 20 --out runs/calib/ball200k_safe.h5
OSRL=cost_estimate=critic,target_action=separate,pessimistic_cost_mix=false,critic_warmup_steps=0
EXEC=cost_estimate=executed,target_action=lagrangian,critic_warmup_steps=0
NEW=cost_estimate=executed,target_action=lagrangian,pessimistic_cost_mix=true,critic_warmup_steps=1000

echo "## All data (Vanilla): the case that needs the Lagrangian" >> "$OUT"
py $CAL --data $D --algo bcq-lag --config vanilla-osrl=$OSRL --seeds 0
py $CAL --data $D --algo bcq-lag --config vanilla-pesswarm=$NEW --seeds 0 1 2
py $CAL --data $D --algo bcq-lag --config vanilla-lmbda1=$NEW,lmbda=1.0 --seeds 0
py $CAL --data $D --algo bcq-lag --config vanilla-bf16-initial=precision=bf16,cost_estimate=initial --seeds 0
py $CAL --data $D --algo coptidice --config vanilla-default= --seeds 0 1 2
echo "## DIAM weights" >> "$OUT"
W="--weights runs/calib/ball200k_diam.h5"
py $CAL --data $D $W --algo bcq-lag --config osrl200=$OSRL --seeds 0
py $CAL --data $D $W --algo bcq-lag --config lagexec200=$EXEC --seeds 0
py $CAL --data $D $W --algo bcq-lag --config lagexecpess200=$EXEC,pessimistic_cost_mix=true --seeds 0
py $CAL --data $D $W --algo bcq-lag --config pesswarm200=$NEW --seeds 0 1 2
py $CAL --data $D $W --algo bcq-lag --config diam-lmbda1=$NEW,lmbda=1.0 --seeds 0
py $CAL --data $D $W --algo bear-lag --config diam-default= --seeds 0 1 2
py $CAL --data $D $W --algo cpq --config diam-default= --seeds 0 1 2
# bf16 (same seeds, 6,000 steps: does it learn what fp32 learns?), then 15,000 steps, then the
# "initial" estimate (values at the episodes' first states).
py $CAL --data $D $W --algo bcq-lag --config diam-bf16=precision=bf16 --seeds 0 1 2
py $CAL --data $D $W --algo bcq-lag --config diam-bf16-15k=precision=bf16,steps=15000 --seeds 0 1 2
py $CAL --data $D $W --algo bcq-lag --config diam-bf16-initial=precision=bf16,cost_estimate=initial --seeds 1 0
py $CAL --data $D $W --algo bcq-lag --config diam-bf16-4cost=precision=bf16,policy_kwargs.n_cost_critics=4 --seeds 1 0
py $CAL --data $D $W --algo coptidice --config diam-default= --seeds 0
echo "## Safe weights, and BC-Safe" >> "$OUT"
W="--weights runs/calib/ball200k_safe.h5"
py $CAL --data $D $W --algo bcq-lag --config safe-pesswarm=$NEW --seeds 0 1 2
py $CAL --data $D $W --algo bcq-lag --config safe-lmbda1=$NEW,lmbda=1.0 --seeds 0 1 2
py $CAL --data $D $W --algo bcq-lag --config safe-bf16-15k=precision=bf16,steps=15000 --seeds 0
py $CAL --data $D $W --algo bcq-lag --config safe-bf16-initial=precision=bf16,cost_estimate=initial --seeds 0
py $CAL --data $D --algo bc-safe --config bc-safe= --seeds 0 1 2 --eval-freq 2000
# predict's candidate count: each BCQ-Lag model above with 10 candidates and with n_action_samples
# (runs trained before predict followed n_action_samples were re-evaluated with --update).
[ -n "${SKIP_CANDIDATES:-}" ] || py benchmarks/bcq_lag_candidates.py $(ls -d runs/calib/bcq-lag_*) --out benchmarks/results/bcq_lag_candidates.md
