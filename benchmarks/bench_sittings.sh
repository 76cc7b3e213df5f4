#!/usr/bin/env bash
# The small-scale sweep in the order that carries the paper's claims first (issue 13, item 3):
# each line is one sitting's share; the job cache skips whatever already ran, so rerunning this
# script (or any line of it) resumes where the last sitting stopped. 2 workers, one thread each.
#   bash benchmarks/bench_sittings.sh            # everything still missing, in order
#   bash benchmarks/bench_sittings.sh --dry-run  # the job counts and time estimates only
# A clean clone has the committed results but no datasets (git-ignored): a line that still has
# jobs to run recollects the data of its tasks first (the collect stage of its estimate), so run
# the lines that share tasks in one sitting.
set -euo pipefail
cd "$(dirname "$0")/.."
DIAM=${DIAM:-.venv/bin/diam}
extra=("$@")
NEW_TASKS=(--task CarCircle --task DroneCircle --task BallRun)
# Done by 2026-12-20 (kept so the script stays the whole sweep; the cache skips them):
# 1. What the claims rest on, on the three tasks run last: DIAM, BCQ-Lag, BC, BC-Safe.
"$DIAM" bench table1 "${NEW_TASKS[@]}" --method DIAM --method BC --method BC-Safe --method BCQ-Lag "${extra[@]}"
# 1b. BCQ-Lag on the safe trajectories, the data-centric baseline DIAM must beat, on all six tasks.
"$DIAM" bench table1 --method BCQ-Lag-Safe "${extra[@]}"
# 1c. BC on DIAM weights there (Figure 4's cheapest row): does DIAM improve BC?
"$DIAM" bench fig4 "${NEW_TASKS[@]}" --method BC+DIAM "${extra[@]}"
# 2. Figure 4 on the three tasks: each learner with and without DIAM.
"$DIAM" bench fig4 "${NEW_TASKS[@]}" "${extra[@]}"
# 3. Highway (leaving the road costs since 2026-12-20; 2 x 100k collect steps), the shortest missing experiment, first.
"$DIAM" bench highway "${extra[@]}"
# 4. Table 2 on the multi-velocity Circle tasks (new velocity band and recipes of 2026-12-20), one
#    task at a time so that a sitting which stops early leaves whole tasks (Car's collection is the longest).
"$DIAM" bench table2 --task BallCircle-MultiVel "${extra[@]}"
# 5. The rest of Table 1 on the three tasks (COptiDICE, CDT; BEAR-Lag and CPQ come from step 2).
#    Done 2026-12-21, DroneCircle's on the data of its new recipe too (Table 1 and Figure 4 complete).
"$DIAM" bench table1 "${NEW_TASKS[@]}" "${extra[@]}"
# 6. Table 2's other two tasks: both done 2026-12-21, DroneCircle-MultiVel on its new recipe
#    (2 x 2M steps at log-std -1). Every job of the sweep has a committed result.
"$DIAM" bench table2 --task DroneCircle-MultiVel "${extra[@]}"
"$DIAM" bench table2 --task CarCircle-MultiVel "${extra[@]}"
