"""Jobs: small picklable specs with a content hash, and the cache that makes sweeps resumable.

A job is ``kind`` + JSON parameters + the jobs it depends on. Its key hashes all three (and
``JOB_FORMAT``), so the same work asked for by two experiments is done once, and any change to
its inputs gives a new key. Each job owns a folder ``<cache>/jobs/<kind>-<key>/`` with its
artifacts (dataset.h5, weights.h5, model.zip) and ``result.json``, written atomically last: a job
whose result.json exists is finished and is skipped, so an interrupted sweep resumes where it
stopped. Failed jobs write no result and are retried on the next run.

result.json holds numbers, status and durations, never a path of this machine (artifact paths
are stored relative to the cache), so the results can be committed to git and the artifacts
left out (benchmarks/bench_cache/.gitignore): a stored result counts as done without its files,
and a job that needs the files (a new weighting on a dataset whose .h5 is gone) reruns the job
that makes them first (``runner.to_run``).

Kinds:
  ``collect``  one PPO-Lagrangian agent through a cost-limit schedule -> its episodes (dataset.h5)
  ``dataset``  the task's dataset: a user's file, or the collected runs merged
  ``weigh``    trajectory weights for one weighting method -> weights.h5 (with the dataset's fingerprint, which train checks)
  ``train``    one learner and seed on one dataset and weighting, then evaluated -> metrics (model.zip)
  ``eval``     a train job's model evaluated again, with more episodes or another way to predict -> metrics
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

JOB_FORMAT = 2  # bump when a job's meaning changes, so stale cached results are not reused (2: collect = a recipe run)
KINDS = ("collect", "dataset", "weigh", "train", "eval")
MODEL_FILE = "model.zip"  # a train job's model, in its folder (its result names no path)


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
    """The job's folder inside the cache; a symlink there is refused, so no job writes outside it."""
    path = Path(cache) / "jobs" / spec.name
    for p in (path.parent, path):
        if p.is_symlink():
            from diam.errors import DiamError

            raise DiamError(f"{p} is a symbolic link; the bench writes only inside its cache folder")
    return path


_warned: set[str] = set()


def warn_damaged(path: Path, what: str) -> None:
    """One ``warning:`` line on stderr per damaged cache record and process (a run reads each
    result several times: plan, estimate, report)."""
    if f"{path}: {what}" not in _warned:
        _warned.add(f"{path}: {what}")
        print(f"warning: {path}: {what}", file=sys.stderr)


def parse_json(raw: bytes) -> tuple[Any, str | None]:
    """Bytes of a cache record as JSON: (value, None), or (None, why not: "not UTF-8 text" or
    "not JSON", nesting too deep included)."""
    try:
        return json.loads(raw.decode("utf-8")), None
    except UnicodeDecodeError:
        return None, "not UTF-8 text"
    except (ValueError, RecursionError):
        return None, "not JSON"


def read_result(path: Path) -> dict[str, Any] | None:
    """A stored result.json as written, or None: missing, or damaged (not UTF-8 JSON of an object:
    an array or a string made the report fail on ``.get``), which warns once and counts as not run,
    so a run replaces it."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError:
        raw, why = None, "unreadable"
    if raw is not None:
        result, why = parse_json(raw)
    if why is not None:
        warn_damaged(path, f"{why}; the job counts as not run")
        return None
    if not isinstance(result, dict):
        warn_damaged(path, f"a JSON {type(result).__name__}, not an object; the job counts as not run")
        return None
    return result


def cached_result(cache: str | os.PathLike, spec: JobSpec) -> dict[str, Any] | None:
    """The stored result of a finished job as written (its ``*_path`` entries relative to the
    cache, see :func:`artifact`), or None (missing or damaged: run it again)."""
    return read_result(job_dir(cache, spec) / "result.json")


def artifact(cache: str | os.PathLike, stored: str) -> Path:
    """A stored ``*_path`` (relative to the cache) as a path on this machine."""
    return Path(cache).resolve() / stored


def _artifacts(cache: str | os.PathLike, result: dict[str, Any]) -> dict[str, Path]:
    """The files a result stands for: those it names (``*_path``: dataset.h5, weights.h5), and a
    finished train job's model, which lies in its folder (train results name no path)."""
    files = {k: artifact(cache, v) for k, v in result.items() if k.endswith("_path") and isinstance(v, str)}
    job = result.get("job")
    if result.get("kind") == "train" and result.get("status") == "ok" and isinstance(job, str) and re.fullmatch(r"train-[0-9a-f]{16}", job):
        files["model_path"] = artifact(cache, f"jobs/{job}/{MODEL_FILE}")
    return files


def artifacts_present(cache: str | os.PathLike, result: dict[str, Any]) -> bool:
    """Whether a result's files exist (``_artifacts``). A result committed to git without them (a
    clean clone) still counts as done; a job that needs the files reruns it."""
    paths = _artifacts(cache, result).values()
    # A run that rebuilt the files and was stopped left them half-written beside the stored result.
    return all(p.exists() and not (p.parent / RUNNING_MARK).exists() for p in paths)


# Present in a job's folder while the job runs: its files are not whole until result.json is written.
RUNNING_MARK = ".running"


def _resolved(cache: str, result: dict[str, Any]) -> dict[str, Any]:
    return {**result, **{k: str(p) for k, p in _artifacts(cache, result).items()}}


def _portable(obj: Any, root: str) -> Any:
    """``obj`` with no absolute path of this machine in it: ``*_path`` entries relative to the cache
    (``root``), and the cache's own folder dropped from any other text (error messages)."""
    if isinstance(obj, dict):
        return {k: os.path.relpath(os.path.abspath(v), root) if k.endswith("_path") and isinstance(v, str)
                else _portable(v, root) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_portable(v, root) for v in obj]
    if isinstance(obj, str):
        return obj.replace(root + os.sep, "")
    return obj


def write_json_atomic(path: Path, obj: Any) -> None:
    """``obj`` as JSON at ``path``, replaced atomically (a reader never sees half a result) with
    the permissions the umask gives (``atomic_path``: a result is as readable as the data)."""
    from diam.utils_io import atomic_path

    with atomic_path(path, force=True) as tmp:
        tmp.write_text(json.dumps(obj, indent=1, sort_keys=True, default=float))


def earlier_build(cache: str | os.PathLike, spec: JobSpec, result: dict) -> bool:
    """A weigh or train result made on another build of its dataset than the stored one (its
    first dependency): a rebuilt dataset reruns its whole column, so no table mixes builds.
    Results from before jobs recorded the fingerprint are not judged."""
    made_on = result.get("dataset_fingerprint")
    if made_on is None or not spec.deps or spec.deps[0].kind != "dataset":
        return False
    current = (cached_result(cache, spec.deps[0]) or {}).get("fingerprint")
    return current is not None and made_on != current


def run_job(spec: JobSpec, cache: str, worker: str | None = None) -> dict[str, Any]:
    """Run one job (or return its stored result when its files are there too). Never raises:
    failures come back as a result with ``status: failed`` and are not stored, so a rerun tries
    again. A job that ran again over a stored result (its files were missing) replaces it.
    ``worker`` (e.g. the Ray node) is recorded in the result, to show where a cluster ran it."""
    root = str(Path(cache).resolve())
    done = cached_result(root, spec)
    if done is not None and artifacts_present(root, done) and not earlier_build(root, spec, done):
        return {**done, "cached": True}
    folder = job_dir(root, spec)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / RUNNING_MARK).touch()  # a stopped rerun leaves it: the files beside an old result are not that result's
    t0 = time.perf_counter()
    try:
        from diam.bench import steps

        deps = []
        for d in spec.deps:
            r = cached_result(root, d)
            if r is None or not artifacts_present(root, r):
                raise RuntimeError(f"dependency {d.describe()} ({d.name}) has no result or its files are missing")
            deps.append(_resolved(root, r))
        result = steps.RUNNERS[spec.kind](spec.params, deps, folder)
    except Exception as exc:  # reported per job; the sweep goes on with the others
        return {
            "status": "failed",
            "job": spec.name,
            "error": _portable(f"{type(exc).__name__}: {exc}", root),
            "traceback": traceback.format_exc(limit=8),
        }
    result = {**result, "job": spec.name, "kind": spec.kind, "params": spec.params, "seconds": time.perf_counter() - t0,
              **({"worker": worker} if worker else {})}
    result.setdefault("status", "ok")
    result = _portable(result, root)
    write_json_atomic(folder / "result.json", result)
    (folder / RUNNING_MARK).unlink(missing_ok=True)
    return {**result, "cached": False}
