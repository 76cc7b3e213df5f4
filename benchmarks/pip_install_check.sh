#!/usr/bin/env bash
# The README's "Install with pip" route, end to end, into a fresh virtual environment:
#   bash benchmarks/pip_install_check.sh [python3] > benchmarks/results/pip_install_check.md
# Needs the package registry (pip downloads torch and the rest); nothing else.
set -euo pipefail
PY=${1:-python3}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
WORK=$(mktemp -d)
trap 'rm -rf "$WORK"' EXIT
start=$(date +%s)
"$PY" -m venv "$WORK/venv"
"$WORK/venv/bin/python" -m pip install -q --upgrade pip
"$WORK/venv/bin/python" -m pip install -q "$ROOT"
"$WORK/venv/bin/python" -m pip install -q --no-deps bullet-safety-gym==1.4.0
installed=$(date +%s)
cd "$WORK"
echo "# pip install check"
echo
echo "\`bash benchmarks/pip_install_check.sh\` on $(date -u +%Y-%m-%d), $("$PY" --version), $(nproc) cores:"
echo "install $((installed - start)) s."
echo
echo '```'
echo "$ pip install <repo> && pip install --no-deps bullet-safety-gym==1.4.0"
"$WORK/venv/bin/python" -m pip check 2>&1 | sed 's/^/pip check: /' || true
echo "$ diam --version"
"$WORK/venv/bin/diam" --version
echo "$ diam collect BallCircle --steps 2048 --cost-limit 20 --out d.h5 --no-progress"
"$WORK/venv/bin/diam" collect BallCircle --steps 2048 --cost-limit 20 --out d.h5 --no-progress 2>&1 | tail -2
echo "$ diam collect Highway-SpeedLimit --steps 64 --cost-limit 1,10,10 --rollout-steps 64 --out h.h5 --no-progress"
"$WORK/venv/bin/diam" collect Highway-SpeedLimit --steps 64 --cost-limit 1,10,10 --rollout-steps 64 --batch-size 32 --out h.h5 --no-progress 2>&1 | tail -2
echo '```'
