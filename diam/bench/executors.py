"""Where jobs run: a local process pool (default) or Ray tasks, behind one small interface.

Both call the same ``jobs.run_job(spec, cache)`` and every job seeds itself, so a sweep gives the
same results on either (tests/test_bench.py compares them). Results travel back by value; the
artifacts (datasets, weights, models) stay in the cache folder, which for a multi-node Ray
cluster must be on storage every node sees (NFS or similar).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Callable, Iterable

from diam.bench.jobs import JobSpec, run_job
from diam.errors import DiamError

BACKENDS = ("process", "ray", "serial")

OnDone = Callable[[JobSpec, dict], None]


def _worker_init() -> None:
    os.environ["OMP_NUM_THREADS"] = "1"
    os.environ.setdefault("PYTHONWARNINGS", "ignore")
    import warnings

    warnings.filterwarnings("ignore")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


class Executor:
    """Run independent jobs; call ``on_done`` as each finishes; return results in input order."""

    def run(self, specs: list[JobSpec], cache: str, on_done: OnDone | None = None) -> list[dict]:
        raise NotImplementedError

    def close(self, interrupted: bool = False) -> None:
        """Release the workers; ``interrupted``: the run was stopped, so running jobs are abandoned
        (they rerun next time) rather than waited for."""


class SerialExecutor(Executor):
    """In this process, one after another (debugging; no parallelism)."""

    def run(self, specs, cache, on_done=None):
        out = []
        for s in specs:
            r = run_job(s, cache)
            if on_done:
                on_done(s, r)
            out.append(r)
        return out


class ProcessExecutor(Executor):
    """``concurrent.futures.ProcessPoolExecutor``, spawned workers (Bullet and torch are not fork-safe
    after initialization), one torch thread each."""

    def __init__(self, max_workers: int = 2) -> None:
        if max_workers < 1:
            raise DiamError(f"--workers must be >= 1, got {max_workers}")
        self.max_workers = max_workers
        self._pool = None

    def _get_pool(self):
        if self._pool is None:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(self.max_workers, mp_context=mp.get_context("spawn"), initializer=_worker_init)
        return self._pool

    def run(self, specs, cache, on_done=None):
        from concurrent.futures import as_completed

        if not specs:
            return []
        pool = self._get_pool()
        futures = {pool.submit(run_job, s, cache): i for i, s in enumerate(specs)}
        out: list[dict | None] = [None] * len(specs)
        for fut in as_completed(futures):
            i = futures[fut]
            try:
                r = fut.result()
            except Exception as exc:  # a worker that died (e.g. killed for memory)
                r = {"status": "failed", "job": specs[i].name, "error": f"worker died: {type(exc).__name__}: {exc}"}
            out[i] = r
            if on_done:
                on_done(specs[i], r)
        return out  # type: ignore[return-value]

    def close(self, interrupted: bool = False) -> None:
        if self._pool is not None:
            if interrupted:  # `kill` or Ctrl-C: stop now, not when the running jobs end minutes later
                stop = getattr(self._pool, "terminate_workers", None)  # (Python 3.14; before it, by hand)
                if stop is not None:
                    stop()
                else:
                    for proc in list(getattr(self._pool, "_processes", {}).values()):
                        proc.terminate()
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


def _check_reachable(address: str, timeout: float = 5.0) -> None:
    """Fail in seconds on a cluster address nobody answers at (Ray itself retries for minutes).

    ``auto`` is looked up by Ray from this machine's session files, so only ``host:port`` and
    ``ray://host:port`` are probed, by opening a TCP connection.
    """
    import socket

    target = address.removeprefix("ray://")
    if address == "auto" or ":" not in target:
        return
    host, _, port = target.rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            pass
    except ValueError:
        raise DiamError(f"--address {address}: expected host:port or ray://host:port") from None
    except OSError as exc:
        raise DiamError(f"cannot reach the Ray cluster at {address}: {exc.strerror or exc}") from None


def _ray_job(spec: JobSpec, cache: str) -> dict:
    import ray

    _worker_init()
    return run_job(spec, cache, worker=f"ray node {ray.get_runtime_context().get_node_id()[:12]}")


class RayExecutor(Executor):
    """Ray tasks (one CPU each, plus ``gpus_per_job`` of a GPU). ``address=None`` starts a local
    Ray instance with ``num_cpus`` CPUs; ``"auto"`` or ``"ray://host:10001"`` joins a cluster."""

    def __init__(self, address: str | None = None, num_cpus: int | None = None, gpus_per_job: float = 0.0) -> None:
        # Ray asks a cluster's GCS for its id 20 times a second apart before giving up; a few
        # tries are enough to tell a live cluster from a dead address.
        os.environ.setdefault("RAY_NUM_REDIS_GET_RETRIES", "4")
        os.environ.setdefault("RAY_BACKEND_LOG_LEVEL", "error")  # its C++ retry warnings, one per second
        try:
            import ray
        except ImportError:
            raise DiamError("--backend ray needs Ray: install the 'ray' extra (uv sync --extra ray)") from None
        self._ray = ray
        self._started = False
        if not ray.is_initialized():
            kwargs = dict(include_dashboard=False, log_to_driver=False, ignore_reinit_error=True,
                          logging_level=logging.WARNING)
            try:
                if address:
                    _check_reachable(address)
                    # Cluster workers get this checkout of diam shipped to them (they need only
                    # the third-party packages installed), so a cluster runs the same code.
                    kwargs["runtime_env"] = {"py_modules": [str(Path(__file__).resolve().parents[1])]}
                    ray.init(address=address, **kwargs)
                else:
                    ray.init(num_cpus=num_cpus, **kwargs)
            except DiamError:
                raise
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise DiamError(f"cannot start or join Ray at {address or 'a local instance'}: {exc}") from None
            except Exception as exc:  # Ray raises a bare Exception when its node times out starting
                # Seen on a 2-core machine under load 8+: the raylet gives the dashboard agent about
                # 15 s to report its ports and aborts the node after that.
                raise DiamError(f"cannot start a local Ray instance: {exc}") from None
            self._started = True
        self._remote = ray.remote(num_cpus=1, num_gpus=gpus_per_job, max_retries=0)(_ray_job)

    def run(self, specs, cache, on_done=None):
        ray = self._ray
        if not specs:
            return []
        refs = [self._remote.remote(s, cache) for s in specs]
        index = {r: i for i, r in enumerate(refs)}
        out: list[dict | None] = [None] * len(specs)
        pending = list(refs)
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            for ref in ready:
                i = index[ref]
                try:
                    r = ray.get(ref)
                except Exception as exc:  # a task whose worker died
                    r = {"status": "failed", "job": specs[i].name, "error": f"ray task failed: {type(exc).__name__}: {exc}"}
                out[i] = r
                if on_done:
                    on_done(specs[i], r)
        return out  # type: ignore[return-value]

    def close(self, interrupted: bool = False) -> None:
        if self._started:
            self._ray.shutdown()
            self._started = False


def make_executor(backend: str, workers: int = 2, address: str | None = None, gpus_per_job: float = 0.0) -> Executor:
    if backend == "process":
        return ProcessExecutor(workers)
    if backend == "ray":
        return RayExecutor(address=address, num_cpus=workers if not address else None, gpus_per_job=gpus_per_job)
    if backend == "serial":
        return SerialExecutor()
    raise DiamError(f"unknown backend '{backend}'; choose one of: {', '.join(BACKENDS)}")


def iter_specs(specs: Iterable[JobSpec]) -> list[JobSpec]:
    """Deduplicate by key, keeping order (two methods can share a weigh job)."""
    seen: dict[str, JobSpec] = {}
    for s in specs:
        seen.setdefault(s.key, s)
    return list(seen.values())
