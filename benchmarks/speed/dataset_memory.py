"""Peak memory of ``load_dataset`` against the raw size of the arrays it returns.

Each load runs in a fresh subprocess, so the numbers are not polluted by the writer. Measured:
peak RSS growth during the load (``VmHWM`` after resetting it via /proc/self/clear_refs, minus RSS before), and the tracemalloc peak
(numpy registers its buffers with tracemalloc). The raw size is the sum of ``nbytes`` of the
loaded arrays (float32 features, bool flags). Two files per size: a diam file (float32, as
``save_dataset`` writes it) and a DSRL-style file (float64 features, float terminals/timeouts).

    uv run --frozen --all-extras python benchmarks/speed/dataset_memory.py --transitions 1000000
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

CHILD = r"""
import gc, json, resource, sys, tracemalloc
from diam.datasets import load_dataset

def status_kib(field):
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1])

gc.collect()
hwm_import = status_kib("VmHWM")
try:  # reset the peak-RSS mark so imports do not count (Linux >= 4.0)
    with open("/proc/self/clear_refs", "w") as fh:
        fh.write("5")
except OSError:
    pass
before = status_kib("VmRSS") * 1024
tracemalloc.start()
ds = load_dataset(sys.argv[1])
_, tm_peak = tracemalloc.get_traced_memory()
tracemalloc.stop()
peak = status_kib("VmHWM") * 1024
raw = sum(getattr(ds, k).nbytes for k in
          ("observations", "next_observations", "actions", "rewards", "costs", "terminals", "timeouts"))
print(json.dumps({"raw": raw, "rss_before": before, "rss_peak": peak, "rss_peak_over_start": peak - before,
                  "hwm_import": hwm_import * 1024, "tracemalloc_peak": tm_peak, "n": ds.n_transitions}))
"""


def write_file(path: Path, n: int, obs_dim: int, act_dim: int, dsrl: bool, episode_len: int = 1000) -> None:
    """Write ``n`` transitions: float32 via h5py like save_dataset, or float64 DSRL style."""
    import h5py

    rng = np.random.default_rng(0)
    ftype = np.float64 if dsrl else np.float32
    ends = np.zeros(n, dtype=bool)
    ends[episode_len - 1 :: episode_len] = True
    ends[-1] = True
    with h5py.File(path, "w") as f:
        # Written in blocks so the writer itself stays small.
        for key, tail in (("observations", (obs_dim,)), ("next_observations", (obs_dim,)), ("actions", (act_dim,)),
                          ("rewards", ()), ("costs", ())):
            d = f.create_dataset(key, shape=(n, *tail), dtype=ftype)
            for s in range(0, n, 100_000):
                e = min(n, s + 100_000)
                block = rng.standard_normal((e - s, *tail))
                d[s:e] = (np.abs(block) if key == "costs" else block).astype(ftype)  # costs are >= 0
        flag = np.float32 if dsrl else bool
        f["terminals"] = np.zeros(n, dtype=flag)
        f["timeouts"] = ends.astype(flag)
        if not dsrl:
            f.attrs["n_complete"] = n
            f.attrs["cost_names"] = '["cost"]'


def measure(path: Path) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", CHILD, str(path)], capture_output=True, text=True, env=env, check=True)
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["rss_ratio"] = res["rss_peak_over_start"] / res["raw"]
    res["tracemalloc_ratio"] = res["tracemalloc_peak"] / res["raw"]
    return res


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--transitions", type=int, default=1_000_000)
    p.add_argument("--obs-dim", type=int, default=18)
    p.add_argument("--act-dim", type=int, default=2)
    p.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = p.parse_args()
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for kind in ("diam-float32", "dsrl-float64"):
            path = Path(tmp) / f"{kind}.h5"
            write_file(path, args.transitions, args.obs_dim, args.act_dim, dsrl=kind.startswith("dsrl"))
            results[kind] = r = measure(path)
            r["file_bytes"] = path.stat().st_size
            path.unlink()
            print(
                f"{kind:13s} n={r['n']:,} raw={r['raw'] / 2**20:.1f} MiB file={r['file_bytes'] / 2**20:.1f} MiB "
                f"peak RSS growth={r['rss_peak_over_start'] / 2**20:.1f} MiB (x{r['rss_ratio']:.2f}) "
                f"tracemalloc peak={r['tracemalloc_peak'] / 2**20:.1f} MiB (x{r['tracemalloc_ratio']:.2f})"
            )
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
