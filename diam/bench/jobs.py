"""Jobs: small picklable specs with a content hash, and the cache that makes sweeps resumable.

A job is ``kind`` + JSON parameters + the jobs it depends on. Its key hashes all three (and
``JOB_FORMAT``), so the same work asked for by two experiments is done once, and any change to
its inputs gives a new key. Each job owns a folder ``<cache>/jobs/<kind>-<key>/`` with its
artifacts (dataset.h5, weights.npy, model.zip) and ``result.json``, written atomically last: a job
whose result.json exists is finished and is skipped, so an interrupted sweep resumes where it
stopped. Failed jobs write no result and are retried on the next run.

Kinds:
  ``collect``  one PPO-Lagrangian agent through a cost-limit schedule -> its episodes (dataset.h5)
  ``dataset``  the task's dataset: a user's file, or the collected runs merged
  ``weigh``    trajectory weights for one weighting method -> weights.npy
  ``train``    one learner and seed on one dataset and weighting, then evaluated -> metrics
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

JOB_FORMAT = 1  # bump when a job's meaning changes, so stale cached results are not reused
KINDS = ("collect", "dataset", "weigh", "train")


def _canonical(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


@dataclass(frozen=True)
class JobSpec:
    """What to run; ``params_json`` keeps the spec hashable and picklable (Ray, process pools)."""

    kind: str
    params_json: str
    deps: tuple["JobSpec", ...] = ()

    @classmethod
    def make(cls, kind: str, params: dict[str, Any], deps: tuple["JobSpec", ...] = ()) -> "JobSpec":
        if kind not in KINDS:
            raise ValueError(f"unknown job kind {kind!r}")
        return cls(kind, _canonical(params), tuple(deps))

    @property
    def params(self) -> dict[str, Any]:
        return json.loads(self.params_json)

    @property
    def key(self) -> str:
        payload = {"v": JOB_FORMAT, "kind": self.kind, "params": json.loads(self.params_json), "deps": [d.key for d in self.deps]}
        return hashlib.sha256(_canonical(payload).encode()).hexdigest()[:16]

    @property
    def name(self) -> str:
        return f"{self.kind}-{self.key}"

    def describe(self) -> str:
        p = self.params
        bits = [p.get(k) for k in ("task", "algo", "weighting", "seed", "run") if p.get(k) is not None]
        return f"{self.kind} " + " ".join(str(b) for b in bits)


def job_dir(cache: str | os.PathLike, spec: JobSpec) -> Path:
    return Path(cache) / "jobs" / spec.name


def cached_result(cache: str | os.PathLike, spec: JobSpec) -> dict[str, Any] | None:
    """The stored result of a finished job, or None (missing or unreadable: run it again).
    Artifact paths are stored relative to the cache (so a cache folder can move) and come back absolute."""
    path = job_dir(cache, spec) / "result.json"
    if not path.exists():
        return None
    try:
        result = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    root = Path(cache).resolve()
    for k, v in result.items():
        if k.endswith("_path") and isinstance(v, str) and not os.path.isabs(v):
            result[k] = str(root / v)
    return result


def _relative_paths(result: dict[str, Any], cache: str) -> dict[str, Any]:
    root = Path(cache).resolve()
    out = dict(result)
    for k, v in result.items():
        if k.endswith("_path") and isinstance(v, str):
            try:
                out[k] = str(Path(v).resolve().relative_to(root))
            except ValueError:  # a user's file outside the cache stays absolute
                pass
    return out


def write_json_atomic(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(obj, fh, indent=1, sort_keys=True, default=float)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def run_job(spec: JobSpec, cache: str) -> dict[str, Any]:
    """Run one job (or return its cached result). Never raises: failures come back as a result
    with ``status: failed`` and are not cached, so a rerun tries again."""
    done = cached_result(cache, spec)
    if done is not None:
        return {**done, "cached": True}
    folder = job_dir(cache, spec)
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        from diam.bench import steps

        deps = []
        for d in spec.deps:
            r = cached_result(cache, d)
            if r is None:
                raise RuntimeError(f"dependency {d.describe()} ({d.name}) has no result")
            deps.append(r)
        result = steps.RUNNERS[spec.kind](spec.params, deps, folder)
    except Exception as exc:  # reported per job; the sweep goes on with the others
        return {
            "status": "failed",
            "job": spec.name,
            "error": f"{type(exc).__name__}: {exc}",
            "traceback": traceback.format_exc(limit=8),
        }
    result = {**result, "job": spec.name, "kind": spec.kind, "params": spec.params, "seconds": time.perf_counter() - t0}
    result.setdefault("status", "ok")
    write_json_atomic(folder / "result.json", _relative_paths(result, cache))
    return {**result, "cached": False}
