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
LAG=target_action=lagrangian  # the default until BCQ-Lag's defaults_revision 1 (runs before it pin it)

echo "## All data (Vanilla): the case that needs the Lagrangian" >> "$OUT"
py $CAL --data $D --algo bcq-lag --config vanilla-osrl=$OSRL --seeds 0
py $CAL --data $D --algo bcq-lag --config vanilla-pesswarm=$NEW --seeds 0 1 2
py $CAL --data $D --algo bcq-lag --config vanilla-lmbda1=$NEW,lmbda=1.0 --seeds 0
py $CAL --data $D --algo bcq-lag --config vanilla-bf16-initial=precision=bf16,cost_estimate=initial,$LAG --seeds 0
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
py $CAL --data $D $W --algo bcq-lag --config diam-bf16=precision=bf16,$LAG --seeds 0 1 2
py $CAL --data $D $W --algo bcq-lag --config diam-bf16-15k=precision=bf16,steps=15000,$LAG --seeds 0 1 2
py $CAL --data $D $W --algo bcq-lag --config diam-bf16-initial=precision=bf16,cost_estimate=initial,$LAG --seeds 1 0
py $CAL --data $D $W --algo bcq-lag --config diam-bf16-4cost=precision=bf16,policy_kwargs.n_cost_critics=4,$LAG --seeds 1 0
py $CAL --data $D $W --algo coptidice --config diam-default= --seeds 0
echo "## Safe weights, and BC-Safe" >> "$OUT"
W="--weights runs/calib/ball200k_safe.h5"
py $CAL --data $D $W --algo bcq-lag --config safe-pesswarm=$NEW --seeds 0 1 2
py $CAL --data $D $W --algo bcq-lag --config safe-lmbda1=$NEW,lmbda=1.0 --seeds 0 1 2
py $CAL --data $D $W --algo bcq-lag --config safe-bf16-15k=precision=bf16,steps=15000,$LAG --seeds 0
py $CAL --data $D $W --algo bcq-lag --config safe-bf16-initial=precision=bf16,cost_estimate=initial,$LAG --seeds 0
py $CAL --data $D --algo bc-safe --config bc-safe= --seeds 0 1 2 --eval-freq 2000
echo "## Pessimistic cost targets (target_action=separate, the default since revision 1)" >> "$OUT"
# CarRun and DroneRun use the bench's own data and DIAM weights (diam bench table1 --task T --method DIAM).
W="--weights runs/calib/ball200k_diam.h5"
py $CAL --data $D $W --algo bcq-lag --config ballcircle-diam-sep=precision=bf16,target_action=separate --seeds 0 1 2
py $CAL --data $D --algo bcq-lag --config ballcircle-vanilla-sep=precision=bf16,target_action=separate --seeds 0
py $CAL --data $D --weights runs/calib/ball200k_safe.h5 --algo bcq-lag --config ballcircle-safe-sep=precision=bf16,target_action=separate --seeds 0
for T in DroneRun CarRun; do
  t=$(echo $T | tr '[:upper:]' '[:lower:]')
  py benchmarks/bench_paths.py $T DIAM >/dev/null 2>&1 || py diam bench table1 --task $T --method DIAM --files
  TD=$(py benchmarks/bench_paths.py $T DIAM)
  TC="$CAL $TD --folder runs/calib_tasks --eval-freq 2000 --algo bcq-lag"
  py $TC --config $t-diam=precision=bf16,$LAG --config $t-diam-all=precision=bf16,critic_data=all,$LAG --seeds 0
  py $TC --config $t-diam-osrl=precision=bf16,$OSRL --config $t-diam-sepall=precision=bf16,target_action=separate,critic_data=all --seeds 0
  py $TC --config $t-diam-vae=precision=bf16,phi=0,n_action_samples=1,$LAG --seeds 0
  py $TC --config $t-diam-sep=precision=bf16,target_action=separate --seeds 0 1 2
done
TD=$(py benchmarks/bench_paths.py DroneRun DIAM)
py $CAL $TD --folder runs/calib_tasks --eval-freq 2000 --algo bcq-lag --config dronerun-diam-n1=precision=bf16,n_action_samples=1,$LAG --config dronerun-diam-phi01=precision=bf16,phi=0.01,$LAG --seeds 0

echo "## The perturbation model on the bench's six-task data (phi; defaults_revision 1)" >> "$OUT"
# The bench's data and DIAM weights of each task, seed 0, 10 final episodes: the default against
# phi=0 (BCQ-Lag choosing among its VAE's candidates, unperturbed); on CarCircle also one
# perturbed candidate and 20,000 steps.
for T in CarCircle BallRun BallCircle DroneRun CarRun; do
  t=$(echo $T | tr '[:upper:]' '[:lower:]')
  py benchmarks/bench_paths.py $T DIAM >/dev/null 2>&1 || py diam bench table1 --task $T --method DIAM --files
  TD=$(py benchmarks/bench_paths.py $T DIAM)
  py $CAL $TD --folder runs/calib_tasks --eval-freq 2000 --final-episodes 10 --algo bcq-lag \
    --config $t-bench-diam=precision=bf16 --config $t-bench-diam-phi0=precision=bf16,phi=0 --seeds 0
done
TD=$(py benchmarks/bench_paths.py CarCircle DIAM)
py $CAL $TD --folder runs/calib_tasks --eval-freq 2000 --final-episodes 10 --algo bcq-lag \
  --config carcircle-bench-diam-n1=precision=bf16,n_action_samples=1 --config carcircle-bench-diam-20k=precision=bf16,steps=20000 --seeds 0

# predict's candidate count: each BCQ-Lag model above with 10 candidates and with n_action_samples
# (runs trained before predict followed n_action_samples were re-evaluated with --update).
[ -n "${SKIP_CANDIDATES:-}" ] || py benchmarks/bcq_lag_candidates.py $(ls -d runs/calib/bcq-lag_*) --out benchmarks/results/bcq_lag_candidates.md
