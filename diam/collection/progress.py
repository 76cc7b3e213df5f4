"""Where a collect run stands, so ``--resume`` continues it without repeating an episode.

The agent is saved atomically after every PPO update (at the start of each rollout; the weights
then stay fixed until the next update, so every episode that finishes before the next save came
from the saved weights and is legitimate data for it). Beside the weights, the agent zip holds
``collect.json`` (plain JSON, never a pickle): the run that saved it, its schedule stage and the
env steps trained so far, and the episodes and rows the dataset had at that moment.

A resumed run continues from that record: it trains only the steps still owed, and it seeds
its envs, sampling noise and minibatch order from ``(seed, run index, stage)`` (:func:`run_seed`),
so no earlier run's episodes can be generated again. Each run's entry in the dataset's ``runs``
attribute says what it really did (``episodes``, ``transitions``, ``env_steps``,
``trained_steps``, ``end``); an entry left ``running`` by a kill is completed from the file's rows
when the next run starts.
"""

from __future__ import annotations

import io
import json
import os
import zipfile
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from diam.errors import DiamError

PROGRESS_ENTRY = "collect.json"


@dataclass(frozen=True)
class Progress:
    """The collect record saved with the agent."""

    run: int  # index of the run that saved it (0: the first, 1: the first resume, ...)
    seed: int  # that run's seed for this stage (run_seed)
    stage: int  # schedule stage the weights belong to (the one they last trained in)
    steps_done: int  # env steps of the schedule trained so far, earlier runs included
    dataset_episodes: int  # episodes in the dataset when it was saved
    dataset_transitions: int  # rows of those episodes


def run_seed(seed: int, run: int, stage: int) -> int:
    """The first run keeps ``seed + stage`` (a file is reproducible from its seed); every resume
    draws from a seed sequence of (seed, run, stage), so no two runs share envs or noise."""
    if run == 0:
        return seed + stage
    return int(np.random.SeedSequence([abs(seed), run, stage]).generate_state(1)[0] % 2**31)


def save_agent(model, path: Path, progress: Progress) -> None:
    """The agent zip and its record, replaced atomically: a kill mid-save leaves the previous file."""
    buf = io.BytesIO()
    model.save(buf)
    with zipfile.ZipFile(buf, "a", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr(PROGRESS_ENTRY, json.dumps(asdict(progress)))
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)


def read_progress(path: Path) -> Progress:
    """The record of an agent zip saved by ``diam collect``."""
    try:
        with zipfile.ZipFile(path) as zf:
            raw = zf.read(PROGRESS_ENTRY) if PROGRESS_ENTRY in zf.namelist() else None
        data = json.loads(raw) if raw is not None else None
        progress = Progress(**data) if isinstance(data, dict) else None
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, TypeError) as exc:
        raise DiamError(f"cannot resume with {path}: it is not a readable agent file ({exc})") from None
    if progress is None:
        raise DiamError(f"cannot resume with {path}: it has no {PROGRESS_ENTRY} (not saved by this diam collect)")
    if not all(isinstance(v, int) and v >= 0 for v in asdict(progress).values()):
        raise DiamError(f"cannot resume with {path}: its {PROGRESS_ENTRY} is damaged")
    return progress


@dataclass(frozen=True)
class ResumePlan:
    """Where the next run starts: its index, the schedule position, and the file's contents."""

    run: int
    stage: int
    steps_done: int
    agent: Path | None  # the saved agent to continue, None for a fresh one
    n_rows: int
    n_episodes: int
    episode_ends: np.ndarray  # (n_rows,) True at the last row of each episode
    saved: Progress | None = None  # the agent's record


def fresh_plan() -> ResumePlan:
    return ResumePlan(run=0, stage=0, steps_done=0, agent=None, n_rows=0, n_episodes=0, episode_ends=np.zeros(0, bool))


def plan_resume(out: Path, agent: Path, env_id: str, stage_steps: list[int]) -> ResumePlan:
    """Read ``out`` and the agent's record (nothing is written) and check they can be continued.

    Raises a one-line ``DiamError`` for a file not made by ``diam collect`` (a DSRL file: the
    seven arrays and no ``n_complete`` / ``runs``), another task, an agent that does not belong to
    the file, or a run with no steps left to train.
    """
    import h5py

    from diam.datasets.format import read_attrs

    try:
        with h5py.File(out, "r") as f:
            attrs = read_attrs(f, out)
            n_rows = attrs.get("n_complete", -1)
            n_stored = f["rewards"].shape[0]
            ends = (f["terminals"][: max(n_rows, 0)] | f["timeouts"][: max(n_rows, 0)]) if n_rows > 0 else np.zeros(0, bool)
    except (OSError, KeyError, ValueError) as exc:
        raise DiamError(f"cannot resume {out}: cannot read it ({exc})") from None
    if n_rows < 0 or not isinstance(attrs.get("runs"), list):
        raise DiamError(f"cannot resume {out}: it was not written by diam collect (no n_complete / runs attributes)")
    if n_rows > n_stored:
        raise DiamError(f"cannot resume {out}: attribute n_complete says {n_rows} rows but it holds {n_stored}: file is corrupt")
    if attrs.get("env_id") != env_id:
        raise DiamError(f"cannot resume {out}: it holds {attrs.get('env_id')}, not {env_id}")
    _check_runs(attrs["runs"], out, n_rows)
    n_episodes = int(np.count_nonzero(ends))
    run = len(attrs["runs"])
    if not agent.exists():
        # Killed before the first save (or the agent was removed): a fresh agent, new seeds.
        return ResumePlan(run, 0, 0, None, n_rows, n_episodes, ends)
    progress = read_progress(agent)
    if progress.dataset_transitions > n_rows or progress.dataset_episodes > n_episodes:
        raise DiamError(
            f"cannot resume: {agent} was saved when {out} had {progress.dataset_episodes} episodes, "
            f"it has {n_episodes}; they do not belong together"
        )
    if progress.steps_done >= sum(stage_steps):
        raise DiamError(
            f"nothing to resume: {agent} has trained {progress.steps_done} steps, --steps asks {sum(stage_steps)} "
            "(with --resume, --steps counts the whole collection, earlier runs included)"
        )
    return ResumePlan(max(run, progress.run + 1), progress.stage, progress.steps_done, agent, n_rows, n_episodes, ends, progress)


# The counts a run's entry may carry (close_killed_runs does arithmetic on them).
_RUN_COUNTS = ("run", "first_row", "first_step", "transitions", "episodes", "trained_steps", "env_steps")


def _check_runs(runs: list, out: Path, n_rows: int) -> None:
    """The ``runs`` attribute as diam collect writes it: one object per run, counts that are
    integers >= 0, first rows in order within the file. Checked before the resume appends its
    own entry, so a crafted attribute is refused with the file unchanged."""
    last = 0
    for i, entry in enumerate(runs):
        if not isinstance(entry, dict):
            raise DiamError(f"cannot resume {out}: entry {i} of its runs attribute is {entry!r}, not a run record: file is corrupt")
        for key in _RUN_COUNTS:
            v = entry.get(key, 0)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise DiamError(f"cannot resume {out}: run {i} has {key}={v!r}, not a count: file is corrupt")
        if "first_row" in entry:
            if not last <= entry["first_row"] <= n_rows:
                raise DiamError(f"cannot resume {out}: run {i} starts at row {entry['first_row']}, outside rows "
                                f"{last}-{n_rows} of the file: file is corrupt")
            last = entry["first_row"]


def close_killed_runs(runs: list[dict[str, Any]], plan: ResumePlan) -> list[dict[str, Any]]:
    """Complete the entries a kill left ``running`` from what the files really hold.

    A run's rows go from its ``first_row`` to the next run's (or the file's end). Its trained
    steps are those its last agent save holds (none if the agent on disk is an earlier run's).
    Its env steps are those recorded at its last save, or more where its rows or training say so:
    steps taken after its last finished episode left no trace.
    """
    out = [dict(r) for r in runs]
    for i, entry in enumerate(out):
        if entry.get("end") != "running" or "first_row" not in entry:
            continue
        stop = next((r["first_row"] for r in out[i + 1 :] if "first_row" in r), plan.n_rows)
        rows = stop - entry["first_row"]
        trained = int(entry.get("trained_steps", 0))
        if plan.saved is not None and "first_step" in entry:
            trained = plan.saved.steps_done - entry["first_step"] if plan.saved.run == entry.get("run") else 0
        entry.update(
            transitions=rows,
            episodes=int(np.count_nonzero(plan.episode_ends[entry["first_row"] : stop])),
            trained_steps=trained,
            env_steps=max(int(entry.get("env_steps", 0)), rows, trained),
            end="killed",
        )
    return out
