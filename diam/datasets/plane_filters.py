"""Post-processing filters in the reward-cost return plane, after DSRL (Liu et al. 2023, "Datasets
and Benchmarks for Offline Safe Reinforcement Learning", section 4): their datasets keep every
trajectory of many agents and then reshape the spread of (cost return, reward return) points.

Each filter returns a mask of the episodes it keeps; :class:`PlaneFilter` applies them in a fixed
order (warm-up, outliers, regions, frontier, density), each on what the earlier ones kept, and
:func:`subset_episodes` builds the filtered dataset. Nothing here changes its input.

The x axis is one constraint's cost return (``cost``) or, by default, the sum over constraints
(the DSRL file's ``costs`` column); the y axis is the reward return.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from diam import checks
from diam.datasets.format import OfflineDataset
from diam.datasets.trajectories import Trajectories
from diam.errors import DiamError

# Median absolute deviation to the standard deviation of a normal sample.
_MAD_TO_STD = 1.4826


def plane_points(traj: Trajectories, cost: str | None) -> tuple[np.ndarray, np.ndarray]:
    """(cost return, reward return) per episode; ``cost`` names one constraint, None sums them."""
    if cost is None:
        return traj.cost_returns.sum(axis=1), traj.returns
    if cost not in traj.cost_names:
        raise DiamError(f"unknown cost '{cost}'; the dataset's costs are: {', '.join(traj.cost_names)}")
    return traj.cost_returns[:, traj.cost_names.index(cost)], traj.returns


def after_warmup(traj: Trajectories, runs, skip: int) -> np.ndarray:
    """Drop the episodes that start within the first ``skip`` rows of their run, ``runs`` being
    (first row, end row) ranges: a fresh agent's first episodes are near-random and crowd the
    low-reward corner (rows are env steps over all envs, since every finished episode is
    written). Episodes outside every range (a scripted driver's, say) are kept."""
    keep = np.ones(traj.n, dtype=bool)
    for start, end in runs:
        keep &= ~((traj.starts >= start) & (traj.starts < end) & (traj.starts - start < skip))
    return keep


def within_outlier_bound(x: np.ndarray, y: np.ndarray, z: float) -> np.ndarray:
    """Keep points whose robust z-score (distance to the median in units of 1.4826 MAD) is at most
    ``z`` on both axes; an axis with no spread (MAD 0) keeps every point."""
    keep = np.ones(x.shape[0], dtype=bool)
    for v in (x, y):
        med = np.median(v)
        mad = _MAD_TO_STD * np.median(np.abs(v - med))
        if mad > 0:
            keep &= np.abs(v - med) <= z * mad
    return keep


def outside_regions(x: np.ndarray, y: np.ndarray, regions) -> np.ndarray:
    """DSRL's in-painting: drop every point inside any (cost_lo, cost_hi, reward_lo, reward_hi) box,
    leaving a hole a learner must generalize across."""
    keep = np.ones(x.shape[0], dtype=bool)
    for c_lo, c_hi, r_lo, r_hi in regions:
        keep &= ~((x >= c_lo) & (x <= c_hi) & (y >= r_lo) & (y <= r_hi))
    return keep


def frontier(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The reward frontier at each point's cost: the best reward among points of no higher cost
    (the upper Pareto envelope, a non-decreasing step function of cost)."""
    order = np.argsort(x, kind="stable")
    best = np.maximum.accumulate(y[order])
    # Points of equal cost share the envelope's value at the last of them.
    xs = x[order]
    last = np.searchsorted(xs, xs, side="right") - 1
    out = np.empty_like(y, dtype=np.float64)
    out[order] = best[last]
    return out


def frontier_gap(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """How far below the frontier each point lies, as a fraction of the reward range (0 on it)."""
    span = float(y.max() - y.min())
    gap = frontier(x, y) - y
    return gap / span if span > 0 else np.zeros_like(gap)


def density_capped(x: np.ndarray, y: np.ndarray, bins: tuple[int, int], max_per_bin: int | None,
                   min_per_bin: int, rng: np.random.Generator) -> np.ndarray:
    """DSRL's density filter: a ``bins`` = (cost bins, reward bins) grid over the points' range;
    a cell with more than ``max_per_bin`` points keeps that many at random, a cell with fewer than
    ``min_per_bin`` loses them all (sparse stragglers)."""
    def cell(v: np.ndarray, n: int) -> np.ndarray:
        lo, hi = float(v.min()), float(v.max())
        if hi <= lo:
            return np.zeros(v.shape[0], dtype=np.int64)
        return np.minimum(((v - lo) / (hi - lo) * n).astype(np.int64), n - 1)

    ids = cell(x, bins[0]) * bins[1] + cell(y, bins[1])
    keep = np.zeros(x.shape[0], dtype=bool)
    for c in np.unique(ids):
        members = np.flatnonzero(ids == c)
        if members.size < min_per_bin:
            continue
        if max_per_bin is not None and members.size > max_per_bin:
            members = rng.choice(members, size=max_per_bin, replace=False)
        keep[members] = True
    return keep


@dataclass(frozen=True)
class FilterStep:
    name: str
    kept: int  # episodes left after this step
    dropped: int


@dataclass(frozen=True)
class FilterResult:
    keep: np.ndarray  # (N,) bool over the source's episodes
    steps: tuple[FilterStep, ...]

    @property
    def n_kept(self) -> int:
        return int(self.keep.sum())


@dataclass(frozen=True)
class PlaneFilter:
    """What to drop, checked when built. Every option at its default drops nothing.

    ``skip_steps``: episodes starting in a run's first N rows. ``outlier_z``: points beyond this
    robust z-score on either axis. ``regions``: (cost_lo, cost_hi, reward_lo, reward_hi) boxes.
    ``frontier_below``: points more than this fraction of the reward range below the frontier at
    their cost (what a policy-regularized learner should not imitate). ``frontier_near``: DSRL's
    epsilon, points within this fraction of the frontier (a harder dataset). ``bins`` with
    ``max_per_bin`` / ``min_per_bin``: the density grid. ``seed`` draws the density filter's
    subsample.
    """

    cost: str | None = None
    skip_steps: int = 0
    outlier_z: float | None = None
    regions: tuple[tuple[float, float, float, float], ...] = ()
    frontier_below: float | None = None
    frontier_near: float | None = None
    bins: tuple[int, int] | None = None
    max_per_bin: int | None = None
    min_per_bin: int = 1
    seed: int = 0

    def __post_init__(self) -> None:
        def put(**values: Any) -> None:
            for k, v in values.items():
                object.__setattr__(self, k, v)

        put(skip_steps=checks.integer(self.skip_steps, "skip steps", 0),
            min_per_bin=checks.integer(self.min_per_bin, "min per bin", 1),
            seed=checks.seed(self.seed))
        if self.outlier_z is not None:
            put(outlier_z=checks.finite_float(self.outlier_z, "outlier z", 0.0))
        for name in ("frontier_below", "frontier_near"):
            if getattr(self, name) is not None:
                put(**{name: checks.finite_float(getattr(self, name), name.replace("_", " "), 0.0, 1.0)})
        regions = []
        for r in self.regions:
            box = tuple(checks.numbers(r, "region"))
            if len(box) != 4 or not all(np.isfinite(box)):
                raise DiamError(f"a region is 4 finite numbers cost_lo,cost_hi,reward_lo,reward_hi, got {r!r}")
            if box[0] > box[1] or box[2] > box[3]:
                raise DiamError(f"region {','.join(f'{v:g}' for v in box)} has a low end above its high end")
            regions.append(box)
        put(regions=tuple(regions))
        if self.bins is not None:
            b = tuple(checks.integer(v, "bins", 1) for v in checks.numbers(self.bins, "bins", int))
            if len(b) == 1:
                b = (b[0], b[0])
            if len(b) != 2:
                raise DiamError(f"bins is one number or two (cost bins, reward bins), got {self.bins!r}")
            put(bins=b)
        if self.max_per_bin is not None:
            put(max_per_bin=checks.integer(self.max_per_bin, "max per bin", 1))
        if self.bins is None and (self.max_per_bin is not None or self.min_per_bin != 1):
            raise DiamError("max per bin and min per bin need bins (the density grid)")
        if self.bins is not None and self.max_per_bin is None and self.min_per_bin == 1:
            raise DiamError("bins without max per bin or min per bin drops nothing; give one of them")
        if self.max_per_bin is not None and self.max_per_bin < self.min_per_bin:
            raise DiamError(f"max per bin ({self.max_per_bin}) is below min per bin ({self.min_per_bin})")

    @property
    def empty(self) -> bool:
        return self == PlaneFilter(cost=self.cost, seed=self.seed)

    def to_dict(self) -> dict[str, Any]:
        """The options as recorded in the filtered file (defaults left out)."""
        default = PlaneFilter()
        out = {k: v for k, v in asdict(self).items() if v != getattr(default, k)}
        return {k: [list(r) for r in v] if k == "regions" else list(v) if isinstance(v, tuple) else v for k, v in out.items()}

    def apply(self, traj: Trajectories, runs=None) -> FilterResult:
        """The mask of kept episodes and what each step dropped; ``runs`` are the (first row, end
        row) ranges the warm-up skip counts from (default: the whole file is one run)."""
        x_all, y_all = plane_points(traj, self.cost)
        keep = np.ones(traj.n, dtype=bool)
        steps: list[FilterStep] = []

        def step(name: str, mask_on_kept) -> None:
            idx = np.flatnonzero(keep)
            if idx.size:
                keep[idx[~mask_on_kept(x_all[idx], y_all[idx])]] = False
            kept = int(keep.sum())
            steps.append(FilterStep(name, kept, (steps[-1].kept if steps else traj.n) - kept))

        if self.skip_steps:
            bounds = [(0, int(traj.starts[-1]) + 1)] if runs is None else runs
            warm = after_warmup(traj, bounds, self.skip_steps)
            step(f"skip each run's first {self.skip_steps} steps", lambda x, y: warm[keep])
        if self.outlier_z is not None:
            step(f"outliers beyond z {self.outlier_z:g}", lambda x, y: within_outlier_bound(x, y, self.outlier_z))
        if self.regions:
            step(f"in-paint {len(self.regions)} region(s)", lambda x, y: outside_regions(x, y, self.regions))
        if self.frontier_below is not None:
            step(f"more than {self.frontier_below:g} below the frontier", lambda x, y: frontier_gap(x, y) <= self.frontier_below)
        if self.frontier_near is not None:
            step(f"within {self.frontier_near:g} of the frontier", lambda x, y: frontier_gap(x, y) > self.frontier_near)
        if self.bins is not None:
            rng = np.random.default_rng(self.seed)
            step(f"density grid {self.bins[0]}x{self.bins[1]}",
                 lambda x, y: density_capped(x, y, self.bins, self.max_per_bin, self.min_per_bin, rng))
        return FilterResult(keep, tuple(steps))


def runs_of(ds: OfflineDataset) -> list[tuple[int, int]]:
    """The (first row, end row) of each learning agent's run in the file, where a warm-up counts:
    a merged file's ``merged_from`` parts carry theirs (`diam data merge`, the bench); a scripted
    driver's file (``algo`` CarFollowing) has none; a collect file's ``runs`` entries start at
    their ``first_row``s; a file that records nothing is one run."""
    def row_ok(row) -> bool:
        return isinstance(row, (int, np.integer)) and not isinstance(row, bool) and 0 <= row <= ds.n_transitions

    parts = ds.attrs.get("merged_from")
    if isinstance(parts, list) and parts and all(isinstance(p, dict) and "runs" in p for p in parts):
        return [(int(a), int(b)) for p in parts for a, b in (p["runs"] if isinstance(p["runs"], list) else ())
                if row_ok(a) and row_ok(b) and a < b]
    if ds.attrs.get("algo") == SCRIPTED_ALGO:
        return []
    starts = {0}
    runs = ds.attrs.get("runs")
    for r in runs if isinstance(runs, list) else ():
        if isinstance(r, dict) and row_ok(r.get("first_row")) and r["first_row"] < ds.n_transitions:
            starts.add(int(r["first_row"]))
    edges = sorted(starts) + [ds.n_transitions]
    return list(zip(edges[:-1], edges[1:]))


# The ``algo`` attribute of `diam drive`'s files: a scripted behaviour, no agent that warms up.
SCRIPTED_ALGO = "CarFollowing"


def merge_datasets(parts: list[OfflineDataset], names: list[str], attrs: dict[str, Any] | None = None) -> OfflineDataset:
    """The episodes of ``parts`` (one task, same sizes and costs) in order, as one dataset whose
    ``merged_from`` names each part (``names``), its fingerprint and its runs as rows of the
    merged file, so a warm-up skip counts from each run's own first row."""
    from diam.datasets.weights_file import dataset_fingerprint

    first = parts[0]
    for p in parts[1:]:
        if (p.obs_dim, p.act_dim) != (first.obs_dim, first.act_dim) or list(p.cost_names) != list(first.cost_names):
            raise DiamError(f"cannot merge {p.path}: its obs/action sizes {p.obs_dim}/{p.act_dim} and costs "
                            f"{', '.join(p.cost_names)} differ from {first.path}'s {first.obs_dim}/{first.act_dim}, "
                            f"{', '.join(first.cost_names)}")
        if p.env_id and first.env_id and p.env_id != first.env_id:
            raise DiamError(f"cannot merge {p.path}: it holds {p.env_id}, {first.path} holds {first.env_id}")
    offsets = np.cumsum([0] + [p.n_transitions for p in parts])
    merged_from = [{"file": name, "fingerprint": dataset_fingerprint(p), "transitions": p.n_transitions,
                    "algo": p.attrs.get("algo"), "runs": [[int(a + off), int(b + off)] for a, b in runs_of(p)]}
                   for name, p, off in zip(names, parts, offsets)]
    # The parts' run records no longer match the rows (and a merged file is no collect to resume).
    kept = {k: v for k, v in first.attrs.items() if k not in ("runs", "n_complete")}
    keys = ("observations", "next_observations", "actions", "rewards", "costs", "terminals", "timeouts")
    return OfflineDataset(**{k: np.concatenate([getattr(p, k) for p in parts]) for k in keys},
                          cost_names=list(first.cost_names), attrs={**kept, **(attrs or {}), "merged_from": merged_from})


def filter_dataset(ds: OfflineDataset, flt: "PlaneFilter", name: str | None = None):
    """``ds``'s episodes that ``flt`` keeps, as a dataset recording the filter and the source
    (``name``, fingerprint, episodes before and after); returns (dataset, trajectories, result)."""
    from diam.datasets.weights_file import dataset_fingerprint

    traj = Trajectories.from_dataset(ds)
    result = flt.apply(traj, runs_of(ds))
    attrs = {k: v for k, v in ds.attrs.items() if k not in ("runs", "n_complete")}
    attrs["filter"] = flt.to_dict()
    attrs["filtered_from"] = {"file": name, "fingerprint": dataset_fingerprint(ds), "episodes": traj.n,
                              "kept": result.n_kept, "steps": [step.__dict__ for step in result.steps]}
    return subset_episodes(ds, traj, result.keep, attrs), traj, result


def subset_episodes(ds: OfflineDataset, traj: Trajectories, keep: np.ndarray, attrs: dict[str, Any]) -> OfflineDataset:
    """A new dataset of the kept episodes, in their order; ``attrs`` replace the source's."""
    if not keep.any():
        raise DiamError("the filter keeps no episode; loosen it")
    rows = np.repeat(keep, traj.lengths)
    keys = ("observations", "next_observations", "actions", "rewards", "costs", "terminals", "timeouts")
    return OfflineDataset(**{k: getattr(ds, k)[rows] for k in keys}, cost_names=list(ds.cost_names), attrs=attrs)
