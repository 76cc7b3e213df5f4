#!/usr/bin/env bash
# A real multi-node `diam bench`: a local Ray cluster of two nodes on this machine (a head and a
# second `ray start --address` node, each with its own temp dir and one CPU), the bench joining it
# with --address (so diam is shipped to the nodes by `runtime_env`), the job cache on storage both
# nodes share. A tiny fig5 run (a 3,000-step dataset, 1 seed, 100 gradient steps, 2 episodes) is
# enough to show that jobs run on both nodes and that the results match a run in one process.
#
#   bash benchmarks/ray_two_node.sh            # writes benchmarks/results/ray_two_node.md
#
# Needs the ray extra (`uv sync --frozen --all-extras`); a few minutes on 2 quiet cores.
set -euo pipefail
cd "$(dirname "$0")/.."
RUN="python3 -m uv run --frozen --all-extras"
WORK=$(mktemp -d)
PORT=${RAY_PORT:-6391}
export RAY_USAGE_STATS_ENABLED=0
# Ray runs its workers at niceness 15; on this shared machine that starves them behind any other
# job, where a cluster node would have nothing else to run.
export RAY_worker_niceness=0
trap '$RUN ray stop --force >/dev/null 2>&1 || true; rm -rf "$WORK"' EXIT

$RUN diam collect BallCircle --steps 3000 -c 20 --seed 0 --out "$WORK/tiny.h5" --no-progress
$RUN ray start --head --port="$PORT" --num-cpus=1 --temp-dir="$WORK/head" --include-dashboard=false >/dev/null
$RUN ray start --address="127.0.0.1:$PORT" --num-cpus=1 --temp-dir="$WORK/node2" >/dev/null
BENCH=(bench fig5 --data "BallCircle=$WORK/tiny.h5" --seeds 1 --steps 100 --episodes 2)
start=$(date +%s)
$RUN diam "${BENCH[@]}" --backend ray --address "127.0.0.1:$PORT" --cache "$WORK/cluster" --out "$WORK/cluster_report"
cluster_s=$(( $(date +%s) - start ))
nodes=$($RUN ray status --address="127.0.0.1:$PORT" | grep -c "^ 1 node_" || true)
$RUN ray stop --force >/dev/null
start=$(date +%s)
$RUN diam "${BENCH[@]}" --backend serial --cache "$WORK/serial" --out "$WORK/serial_report"
serial_s=$(( $(date +%s) - start ))

$RUN python - "$WORK" "$nodes" "$cluster_s" "$serial_s" <<'EOF'
"""Compare the two caches job by job and write the result file."""
import json, os, sys, time
from collections import Counter
from pathlib import Path

work, nodes, cluster_s, serial_s = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
def results(cache):
    return {p.parent.name: json.loads(p.read_text()) for p in (work / cache / "jobs").glob("*/result.json")}
cluster, serial = results("cluster"), results("serial")
metric = lambda r: (r.get("normalized_reward"), r.get("normalized_costs"))
trains = [k for k in cluster if k.startswith("train-")]
same = sum(metric(cluster[k]) == metric(serial.get(k, {})) for k in trains)
where = Counter(r.get("worker", "?") for r in cluster.values())
load = os.getloadavg()[0]
lines = [
    "# A `diam bench` on a two-node Ray cluster",
    "",
    f"`bash benchmarks/ray_two_node.sh`, {time.strftime('%Y-%m-%d', time.gmtime())}, 1-minute load {load:.1f} at the end.",
    "",
    f"- cluster: {nodes} Ray nodes (one CPU each, own temp dirs), the bench joined with `--address` "
    "(diam shipped by `runtime_env`), its cache on storage both nodes share",
    f"- {len(cluster)} jobs ran; jobs per node: " + ", ".join(f"{w}: {n}" for w, n in sorted(where.items())),
    f"- the same bench in one process (`--backend serial`): {same} of {len(trains)} train jobs with the same "
    "normalized reward and cost (seeded)",
    f"- wall time: cluster {cluster_s} s, one process {serial_s} s (tiny jobs: Ray's start-up dominates)",
]
out = Path("benchmarks/results/ray_two_node.md")
out.write_text("\n".join(lines) + "\n")
print(out.read_text())
ok = nodes == 2 and len([w for w in where if w.startswith("ray node")]) == 2 and same == len(trains) > 0
sys.exit(0 if ok else 1)
EOF
