"""`diam bench --backend ray --address` on an address nobody answers at: one line, in seconds."""

import subprocess
import sys
import time

import pytest

pytest.importorskip("ray")


@pytest.mark.parametrize("address", ["127.0.0.1:1", "ray://127.0.0.1:1"])
def test_unreachable_ray_address_fails_fast_with_one_line(tmp_path, address):
    start = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "diam.cli", "bench", "fig5", "--backend", "ray", "--address", address,
         "--cache", str(tmp_path / "cache")],
        capture_output=True, text=True, timeout=120,
    )
    took = time.monotonic() - start
    assert proc.returncode == 1, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert lines == [f"error: cannot reach the Ray cluster at {address}: Connection refused"], proc.stderr
    assert took < 30, f"took {took:.1f} s"
