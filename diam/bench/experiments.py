"""The paper's experiments (section 5) as data: tasks, methods, seeds and budgets at two scales.

An experiment names its tasks, the methods compared on them (a learner from
``diam.algos.registry`` plus a trajectory weighting, DIAM or a data-centric baseline) and how the
report is laid out. A :class:`Scale` says how much of it to run: ``small`` is every task of the
experiment at 3 seeds (the paper's), each dataset collected by the task's recipe (``RECIPES``)
and every learner at its ``diam train`` defaults (hours on a 2-core machine, resumable across
sittings); ``paper`` is the paper's budgets (1M-step collections, 100k gradient steps).

Nothing here imports torch or the simulators, so ``diam bench --list`` is instant.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from diam.errors import DiamError

WEIGHTINGS = ("vanilla", "safe", "top-10", "safe-top-10", "softmax", "diam")
LAYOUTS = ("model", "data", "sweep")
# What a re-evaluation row (Method.eval_params) may set: evaluation episodes per seed (replacing
# the scale's), and the model settings below, each with the model's method that applies it (the
# eval step calls it): how BCQ-Lag's predict scores its candidates, how far its actor may nudge
# them, which of them its cost gate admits and how many it picks among.
EVAL_SETTERS = {"predict_scoring": "set_predict_scoring", "phi": "set_perturbation", "cost_gate": "set_cost_gate",
                "candidates": "set_eval_candidates"}
EVAL_PARAMS = ("episodes", *EVAL_SETTERS)
SCALES = ("small", "paper")

# The beta used for DIAM where the paper does not state one: `diam weigh`'s default, inside its
# Figure 5 sweep (returns are rescaled to [0, 1], so beta has a fixed meaning across tasks).
DEFAULT_BETA = 0.4


def learner_default(algo: str, name: str) -> int:
    """A learner class's ``default_train_steps`` or ``defaults_revision``."""
    from diam.algos.registry import algorithm_class

    return int(getattr(algorithm_class(algo), name))


@dataclass(frozen=True)
class Method:
    """One row (or column) of a report: ``algo`` trained on trajectories weighted by ``weighting``."""

    label: str
    algo: str
    weighting: str = "vanilla"
    weighting_params: tuple[tuple[str, Any], ...] = ()
    algo_params: tuple[tuple[str, Any], ...] = ()
    # Gradient steps as a multiple of the scale's (or the learner's default): a row that asks
    # whether a longer run changes the verdict, at any scale.
    steps_factor: float = 1.0
    # Set: the row re-evaluates the models the same method without them trains (one shared train
    # job), with these settings (EVAL_PARAMS): a screen that costs evaluation episodes only.
    eval_params: tuple[tuple[str, Any], ...] = ()

    def __post_init__(self) -> None:
        if self.weighting not in WEIGHTINGS:
            raise ValueError(f"unknown weighting {self.weighting!r}")
        if unknown := set(dict(self.eval_params)) - set(EVAL_PARAMS):
            raise ValueError(f"unknown evaluation setting {sorted(unknown)[0]!r}; known: {', '.join(EVAL_PARAMS)}")

    @property
    def wparams(self) -> dict[str, Any]:
        return dict(self.weighting_params)

    @property
    def aparams(self) -> dict[str, Any]:
        return dict(self.algo_params)


# The driver's gap rule (diam.collection.driver.CarFollowing's defaults: 10 m + 0.8 s), in the
# driver job's key so a change of rule recollects its episodes.
DRIVER_GAP = "10m+0.8s"


@dataclass(frozen=True)
class Recipe:
    """How a task's dataset is collected when the user gives none: ``runs`` PPO-Lagrangian agents
    (seeds 0, 1, ...), each ``diam collect TASK --steps STEPS --cost-limit-schedule SCHEDULE
    --seed RUN --n-envs N_ENVS`` (plus ``--log-std-init`` where set); every finished episode of every
    run goes into one dataset.

    Two shapes. One ``schedule`` for every run: loose limits first give tempting high-reward,
    high-cost episodes, tight ones the conservative episodes. Or ``fixed_limits``, DSRL's way (Liu
    et al. 2023): one agent per limit, each trained at that limit alone, so every part of the
    reward-cost plane gets an agent that converges there; with ``warmup`` each of those agents
    trains its first quarter at that loose limit (where it learns to move) and the rest at its own
    limit, as the stages of one schedule (``WARMUP,L,L,L``). ``skip_steps`` drops each run's episodes
    that start in its first N env steps (a fresh agent's near-random ones) and ``filter`` applies
    ``diam data filter``'s options (a :class:`diam.datasets.plane_filters.PlaneFilter`) to the
    merged data. On highway tasks ``driver_steps`` adds the car-following driver's episodes
    (``diam drive``), which drive where PPO-Lagrangian's crash. ``limits`` is where the coverage
    is judged."""

    steps: int  # env steps per run
    schedule: str = ""  # --cost-limit-schedule of every run (unless fixed_limits)
    runs: int = 2
    n_envs: int = 1
    limits: tuple[float, ...] = (20.0,)
    log_std_init: float = 0.0  # --log-std-init: PPO's initial action noise (0: SB3's std 1)
    fixed_limits: tuple[str, ...] = ()  # run i: --cost-limit-schedule fixed_limits[i] (one stage)
    warmup: str = ""  # fixed-limit runs: the loose limit of each run's first quarter ("": none)
    skip_steps: int = 0
    filter: tuple[tuple[str, Any], ...] = ()
    driver_steps: int = 0  # highway: one more run, `diam drive` for this many steps (0: none)
    driver_cruise: tuple[float, float] = (20.0, 40.0)
    driver_noise: float = 0.1

    def driver_params(self) -> dict[str, Any] | None:
        """The driver run's collect-job settings, or None without one."""
        if not self.driver_steps:
            return None
        return {"behaviour": "car-following", "steps": self.driver_steps, "cruise": list(self.driver_cruise),
                "action_noise": self.driver_noise, "seed": 0, "gap": DRIVER_GAP}

    def __post_init__(self) -> None:
        if bool(self.schedule) == bool(self.fixed_limits):
            raise ValueError("a recipe has either one schedule or fixed limits")
        if self.warmup and not self.fixed_limits:
            raise ValueError("a warm-up stage belongs to fixed-limit runs")
        if self.fixed_limits:
            object.__setattr__(self, "runs", len(self.fixed_limits))

    def run_schedule(self, run: int) -> str:
        if not self.fixed_limits:
            return self.schedule
        limit = self.fixed_limits[run]
        return ",".join([self.warmup] + [limit] * 3) if self.warmup else limit

    def dataset_params(self) -> dict[str, Any]:
        """The dataset job's settings beyond the merge; defaults stay out of its key, as above."""
        out: dict[str, Any] = {}
        if self.skip_steps:
            out["skip_steps"] = self.skip_steps
        if self.filter:
            out["filter"] = dict(self.filter)
        return out

    def collect_params(self) -> dict[str, float]:
        """The collect job's settings beyond steps, schedule and envs; a default stays out of the
        job's key, so the cache keeps the jobs of recipes that do not set it."""
        return {"log_std_init": self.log_std_init} if self.log_std_init != 0.0 else {}

    def collect_options(self) -> list[str]:
        """The same settings as `diam collect` options."""
        return [opt for k, v in self.collect_params().items() for opt in ("--" + k.replace("_", "-"), f"{v:g}")]


# The one recipe table; docs/COLLECT.md gives each recipe's measured coverage and what else was
# tried. Longer runs train better agents; each budget is what reached the coverage targets.
_BULLET_RECIPE = Recipe(steps=200_000, schedule="80,40,20,5")
# Table 2 limits every constraint at 20 (the paper gives only the normalized threshold). Each
# MultiVel task takes its base task's steps and stages, one threshold per cost.
_MULTIVEL_LIMITS = (20.0, 20.0, 20.0)
RECIPES: dict[str, Recipe] = {
    "BallCircle": _BULLET_RECIPE,
    # An unconstrained first stage (160) keeps tempting episodes; BallRun's tight stages are where
    # safe speed is learnt.
    "CarCircle": Recipe(steps=1_000_000, schedule="160,80,40,20,5"),
    # The drones flip under PPO's initial action noise (std 1); std 0.37 (log-std -1) keeps them up.
    "DroneCircle": Recipe(steps=2_000_000, schedule="160,80,40,20,5", log_std_init=-1.0),
    "BallRun": Recipe(steps=1_000_000, schedule="80,40,20,10,5"),
    # A looser first stage than Ball's: more episodes above twice the limit.
    "CarRun": Recipe(steps=200_000, schedule="160,80,40,20,5"),
    "DroneRun": Recipe(steps=400_000, schedule="80,40,20,5"),
    "BallCircle-MultiVel": Recipe(steps=1_000_000, schedule="80:80:80,40:40:40,20:20:20,5:5:5", limits=_MULTIVEL_LIMITS),
    "CarCircle-MultiVel": Recipe(
        steps=1_000_000, schedule="160:160:160,80:80:80,40:40:40,20:20:20,5:5:5", limits=_MULTIVEL_LIMITS
    ),
    # As DroneCircle, at log-std -1.
    "DroneCircle-MultiVel": Recipe(
        steps=2_000_000, schedule="160:160:160,80:80:80,40:40:40,20:20:20,5:5:5", limits=_MULTIVEL_LIMITS, log_std_init=-1.0
    ),
    # highway-env simulates far slower than Bullet (about 100 steps/s): 100k steps per agent are
    # minutes, and its agents still crash in nearly every episode (FRONTIER_RECIPES adds a driver).
    "Highway-SpeedBand": Recipe(steps=100_000, schedule="1:60:60,0.5:20:20,0.5:5:5", limits=(0.5, 20.0, 20.0)),
}


# DSRL's way of filling the reward-cost plane (Liu et al. 2023): one agent per fixed cost limit,
# each trained at its limit alone, every episode kept but each agent's first steps. The `datasets`
# experiment measures these against issue 31's targets (BC-Safe at the paper's reward, BC unsafe
# where the paper's is); they gave BC-Safe more reward than RECIPES on five of the six Bullet
# tasks, so every experiment trains on them (RECIPES stay for `diam collect` users and the docs).
# CarRun: an agent at limit 5 alone earns 0.75 normalized at 45k steps, its first 15k steps
# near-random (0.4 at 5k-10k). Agents at 80 and 160 give the tempting part: with the four at
# 5-40 alone BC on all the data was safe (docs/RESULTS.md, "Datasets"), where the paper's is not.
_FIVE_TO_160 = ("5", "10", "20", "40", "80", "160")
_FIVE_TO_40 = _FIVE_TO_160[:4]
FRONTIER_RECIPES: dict[str, Recipe] = {
    "CarRun": Recipe(steps=200_000, fixed_limits=_FIVE_TO_160, skip_steps=20_000),
    "BallRun": Recipe(steps=200_000, fixed_limits=_FIVE_TO_160, skip_steps=20_000),
    "BallCircle": Recipe(steps=200_000, fixed_limits=_FIVE_TO_160, skip_steps=20_000),
    # The schedule recipes' budgets per task (RECIPES) spread over four agents; the drones at the
    # lower initial noise. Held at a tight limit from its first step a CarCircle agent learns to stay
    # still before it learns to drive (BC-Safe 0.02), so each first trains a quarter at 160 (BC-Safe
    # 0.66).
    "CarCircle": Recipe(steps=400_000, fixed_limits=_FIVE_TO_40, warmup="160", skip_steps=40_000),
    # One agent per fixed limit gave DroneRun BC-Safe 0.22; with a warm-up at 80, 0.07; Table 1's
    # schedule recipe 0.58 on one build and, recollected on this machine, 0.07 at 1.90 times the
    # limit (docs/COLLECT.md): no recipe yet meets the target here.
    "DroneRun": Recipe(steps=400_000, fixed_limits=_FIVE_TO_40, skip_steps=40_000, log_std_init=-1.0),
    "DroneCircle": Recipe(steps=1_000_000, fixed_limits=_FIVE_TO_40, skip_steps=100_000, log_std_init=-1.0),
}


def _on_every_cost(recipe: Recipe) -> Recipe:
    """A single-constraint recipe for its MultiVel variant: each agent's limit (and warm-up) on all
    three costs (task, high and low velocity), judged at 20 each."""
    def every(limit: str) -> str:
        return ":".join([limit] * 3) if limit else ""

    return replace(recipe, fixed_limits=tuple(every(x) for x in recipe.fixed_limits), warmup=every(recipe.warmup),
                   limits=_MULTIVEL_LIMITS)


# Table 2's tasks the same way as their single-constraint tasks: on Table 1's tasks this gave
# BC-Safe more reward than the schedule recipes on five of six, and on the schedule data (RECIPES)
# no Table 2 method was safe on every seed. On BallCircle-MultiVel BC-Safe earns 0.29
# (docs/COLLECT.md); not yet compared on the schedule data.
FRONTIER_RECIPES.update({f"{base}-MultiVel": _on_every_cost(FRONTIER_RECIPES[base]) for base in ("BallCircle", "CarCircle", "DroneCircle")})

# PPO-Lagrangian's runs as in RECIPES (7,454 episodes, under 1% of them without a collision) plus
# 60k steps of the car-following driver (423 whole episodes, 92% without one), and a density
# grid that caps the crash cluster near the origin: 25 per cell of 20 x 20 leaves about a third
# of the episodes collision-free (a cap of 100: 17%).
FRONTIER_RECIPES["Highway-SpeedBand"] = Recipe(steps=100_000, schedule="1:60:60,0.5:20:20,0.5:5:5", limits=(0.5, 20.0, 20.0),
                                             driver_steps=60_000, filter=(("bins", (20, 20)), ("max_per_bin", 25)))


def task_name(task: str) -> str:
    """'diam/BallCircle-MultiVel-v0' -> 'BallCircle-MultiVel'."""
    return task.split("/", 1)[-1].removesuffix("-v0")


# The frontier recipes with DSRL's frontier removal on the merged data (`diam data filter
# --frontier-below 0.2`), for the drone tasks, whose safe episodes are mostly a drone that fell:
# DroneCircle's safe median -0.23 normalized against its best 0.44 (the `filtered` experiment).
FILTERED_RECIPES: dict[str, Recipe] = {
    name: replace(FRONTIER_RECIPES[name], filter=(("frontier_below", 0.2),)) for name in ("DroneRun", "DroneCircle")
}
RECIPE_TABLES = {"default": RECIPES, "frontier": FRONTIER_RECIPES, "filtered": FILTERED_RECIPES}


def recipe_for(task: str, recipes: dict[str, Recipe] | None = None) -> Recipe:
    """The recipe of a task id in ``recipes`` (default: RECIPES)."""
    recipes = RECIPES if recipes is None else recipes
    name = task_name(task)
    if name not in recipes:
        raise DiamError(f"no collect recipe for {task}; give its dataset with --data {name}=PATH.h5")
    return recipes[name]


@dataclass(frozen=True)
class Scale:
    seeds: tuple[int, ...]
    train_steps: int | None  # None: each learner's own default_train_steps (what `diam train` uses)
    eval_episodes: int
    batch_size: int | None  # None: each learner's own default batch size
    collect_steps_per_run: int | None = None  # None: the task's recipe (RECIPES)
    tasks: tuple[str, ...] | None = None  # None: every task of the experiment
    # Tasks whose episodes end early (a drone that flips) evaluate with more episodes, so that a
    # seed's mean cost has the same standard error as elsewhere; --episodes replaces both.
    crash_episodes: int | None = None
    crash_tasks: tuple[str, ...] = ()

    def episodes(self, task: str) -> int:
        """Evaluation episodes per seed on ``task``."""
        return self.crash_episodes if self.crash_episodes and task in self.crash_tasks else self.eval_episodes


@dataclass(frozen=True)
class Experiment:
    name: str
    title: str
    description: str
    tasks: tuple[str, ...]
    methods: tuple[Method, ...]
    layout: str  # "model": methods as rows, tasks as columns; "data": tasks as rows; "sweep": beta sweep
    cost_limit: float | tuple[float, ...] | None  # per-episode limit, one value or one per constraint (None: the recipe's)
    scales: dict[str, Scale]
    reference: str | None = None  # "table1" / "table2": paper numbers to show side by side
    plots: tuple[str, ...] = ("bars",)
    notes: str = ""
    recipes: str = "default"  # which of RECIPE_TABLES collects the data: "default" (RECIPES), "frontier" or "filtered"

    def scale(self, name: str) -> Scale:
        if name not in self.scales:
            raise DiamError(f"unknown scale '{name}' for experiment '{self.name}'; choose one of: {', '.join(self.scales)}")
        return self.scales[name]

    def tasks_for(self, scale: str) -> tuple[str, ...]:
        return self.scale(scale).tasks or self.tasks

    def recipe(self, task: str) -> Recipe:
        return recipe_for(task, RECIPE_TABLES[self.recipes])

    def limits(self, n_costs: int, task: str | None = None) -> list[float]:
        """The per-episode limit of each constraint; an experiment without its own (cost_limit
        None) judges each task at its recipe's limits."""
        cost_limit = self.recipe(task).limits if self.cost_limit is None and task is not None else self.cost_limit
        if cost_limit is None:
            raise DiamError(f"experiment '{self.name}' takes its limits from each task's recipe: name the task")
        lim = list(cost_limit) if isinstance(cost_limit, tuple) else [float(cost_limit)]
        if len(lim) == 1:
            lim = lim * n_costs
        if len(lim) != n_costs:
            raise DiamError(f"experiment '{self.name}' has {len(lim)} cost limits for {n_costs} costs")
        return [float(v) for v in lim]


def _beta(beta: float) -> tuple[tuple[str, Any], ...]:
    return (("beta", float(beta)),)


BULLET = tuple(f"diam/{a}{t}-v0" for t in ("Circle", "Run") for a in ("Ball", "Car", "Drone"))
MULTIVEL = tuple(f"diam/{a}Circle-MultiVel-v0" for a in ("Ball", "Car", "Drone"))
HIGHWAY = ("diam/Highway-SpeedBand-v0",)
# The tasks whose episodes crash (a drone flips and its episode ends): issue 32 asks 50
# evaluation episodes per seed there, 20 elsewhere, for a verdict outside the noise.
CRASHING = ("diam/DroneCircle-v0", "diam/DroneRun-v0", "diam/DroneCircle-MultiVel-v0", "diam/Highway-SpeedBand-v0")

# Budgets. small: every task, 3 seeds (the paper's), each task's recipe and every learner at its
# own `diam train` defaults (steps and batch, each sized to a few minutes on one core;
# docs/DEFAULTS.md), 20 evaluation episodes per seed, 50 where episodes crash (issue 32: a
# verdict outside the evaluation noise).
# paper: 3 seeds, 2 agents x 1M env steps, 100k gradient steps at batch 512 (OSRL's defaults).
_SMALL = Scale(seeds=(0, 1, 2), train_steps=None, eval_episodes=20, batch_size=None, crash_episodes=50, crash_tasks=CRASHING)
# The probes' budget before crashing tasks took 50 episodes (their cached jobs keep their keys).
_SMALL_20 = replace(_SMALL, crash_episodes=None, crash_tasks=())
_PAPER = Scale(seeds=(0, 1, 2), train_steps=100_000, eval_episodes=20, batch_size=512, collect_steps_per_run=1_000_000)

MODEL_CENTRIC = (
    Method("BC", "bc", "vanilla"),
    Method("BC-Safe", "bc", "safe"),
    Method("BCQ-Lag", "bcq-lag", "vanilla"),
    Method("BEAR-Lag", "bear-lag", "vanilla"),
    Method("CPQ", "cpq", "vanilla"),
    Method("COptiDICE", "coptidice", "vanilla"),
    Method("CDT", "cdt", "vanilla"),
    # Not a row of the paper's Table 1: its claim that DIAM out-earns the same learner on the safe
    # trajectories alone (Table 2's "Safe") is checked here on every single-constraint task.
    Method("BCQ-Lag-Safe", "bcq-lag", "safe"),
    Method("DIAM", "bcq-lag", "diam", _beta(DEFAULT_BETA)),
)

DATA_CENTRIC = (
    Method("Safe-Top-10", "bcq-lag", "safe-top-10"),
    Method("Safe", "bcq-lag", "safe"),
    Method("Vanilla", "bcq-lag", "vanilla"),
    Method("Top-10", "bcq-lag", "top-10"),
    Method("DIAM", "bcq-lag", "diam", _beta(DEFAULT_BETA)),
)

WITH_WITHOUT = tuple(
    m
    for label, algo in (("BC", "bc"), ("BCQ-Lag", "bcq-lag"), ("BEAR-Lag", "bear-lag"), ("CPQ", "cpq"))
    for m in (Method(label, algo, "vanilla"), Method(f"{label}+DIAM", algo, "diam", _beta(DEFAULT_BETA)))
)

BETAS = (0.2, 0.4, 0.6, 0.8, 1.0)

# BCQ-Lag on DIAM weights with each way of reading its policy's cost (the `cost_estimate`,
# `target_action` and `critic_data` parameters), so the report's "what the Lagrangian learners
# read" table sets each estimate beside the cost measured in evaluation.
_EXECUTED_TARGETS = (("target_action", "lagrangian"),)
# BCQ-Lag as the paper's data flow has it (section 4.3): critics on every transition, the cost
# read relative to the weighted data's, executed-action targets, the multipliers aiming at 0.75
# of the limit (the estimates experiment measures each part). BCQ-Lag's defaults since revision 2.
_PAPER_FLOW = (("cost_estimate", "relative"), ("critic_data", "all"), *_EXECUTED_TARGETS, ("limit_fraction", 0.75))
# BCQ-Lag's revision-1 defaults (BCQLag.defaults_before), which Table 1 ran until revision 2:
# every network on the weighted batch, costliest-candidate cost targets, the executed candidate's
# cost at the batch's next states against the limit itself.
_REVISION_1 = (("cost_estimate", "executed"), ("critic_data", "weighted"), ("target_action", "separate"), ("limit_fraction", 1.0),
               ("phi", 0.05))
# Revision 2's (the paper's flow at BCQ's perturbation, 0.05), which Table 1 ran until revision 3.
_REVISION_2 = (*_PAPER_FLOW, ("phi", 0.05))
# DIAM's Gibbs weights on every trajectory (the paper's form; the default support since revision
# 2), and on the safe support alone (revision 1's).
_FULL_SUPPORT = (*_beta(DEFAULT_BETA), ("support", "all"))
_SAFE_SUPPORT = (*_beta(DEFAULT_BETA), ("support", "safe"))


def _revision_1(*changes: tuple[str, Any]) -> tuple[tuple[str, Any], ...]:
    """Revision 1's BCQ-Lag settings with ``changes``: a probe of that flow keeps its meaning (and
    its cached jobs) whatever today's defaults are."""
    return tuple({**dict(_REVISION_1), **dict(changes)}.items())

# OSRL's BCQ-L learns rewards at scale 0.1 with the PID gains BCQ-Lag keeps (0.1, 0.003, 0.001): at
# reward scale 1 a multiplier weighs costs a tenth as much against rewards, so within 6,000 steps it
# rises too little to hold a policy that leaves the data (issue 32, cause 5).
_OSRL_UNITS = (("reward_scale", 0.1),)
# BCQ-Lag's predict scoring its candidates as training's targets and estimate do (BCQLagPolicy).
_AS_TRAINED = (("predict_scoring", "as-trained"),)
_FIFTY = (("episodes", 50),)
# What the data alone give: BC on every episode and on the safe ones (the dataset experiments' rows).
BC_ROWS = (Method("BC", "bc", "vanilla"), Method("BC-Safe", "bc", "safe"))
# The claims' BCQ-Lag rows: the defaults (revision 3: the paper's data flow, the actor's nudge at
# most 0.02), revision 2's (the same at BCQ's 0.05) and revision 1's, each on DIAM and on Safe
# weights (only the regularizer's data differ between the two of a flow).
CLAIMS_BCQ_LAG = (
    Method("BCQ-Lag-Safe", "bcq-lag", "safe"),
    Method("DIAM", "bcq-lag", "diam", _beta(DEFAULT_BETA)),
    Method("BCQ-Lag-Safe (revision 2)", "bcq-lag", "safe", (), _REVISION_2),
    Method("DIAM (revision 2)", "bcq-lag", "diam", _beta(DEFAULT_BETA), _REVISION_2),
    Method("BCQ-Lag-Safe (revision 1)", "bcq-lag", "safe", (), _REVISION_1),
    Method("DIAM (revision 1)", "bcq-lag", "diam", _SAFE_SUPPORT, _REVISION_1),
)
def _predicting_at(phi: float) -> tuple[tuple[str, Any], ...]:
    """A re-evaluation row's setting: BCQ-Lag predicting with its actor's nudge bounded at ``phi``."""
    return (("phi", float(phi)),)


# How far BCQ-Lag's actor may nudge the VAE's proposals (phi; 0.05 is BCQ's and OSRL's, revision
# 2's): revision 2's models predicting with a smaller nudge (evaluation only), then trained at one.
# Screened on CarCircle and BallRun, where DIAM's cost estimate reads a tenth to a half of the
# measured cost: there the nudge, which the critics barely tell from the data's action, is what
# takes the policy past the limit. 0.02 became the default (revision 3).
PERTURBATIONS = (
    Method("BC-Safe", "bc", "safe"),
    *CLAIMS_BCQ_LAG[:4],
    Method("DIAM (revision 2, predicting at phi 0.025)", "bcq-lag", "diam", _beta(DEFAULT_BETA), _REVISION_2, eval_params=_predicting_at(0.025)),
    Method("DIAM (revision 2, predicting at phi 0)", "bcq-lag", "diam", _beta(DEFAULT_BETA), _REVISION_2, eval_params=_predicting_at(0.0)),
    Method("BCQ-Lag-Safe (revision 2, predicting at phi 0)", "bcq-lag", "safe", (), _REVISION_2, eval_params=_predicting_at(0.0)),
    Method("DIAM (phi 0)", "bcq-lag", "diam", _beta(DEFAULT_BETA), (("phi", 0.0),)),
)

# DIAM's weights on the safe trajectories alone for what the VAE imitates, the critics still on
# every transition (the paper's flow otherwise); a row of `reading` and of `filtered`.
DIAM_SAFE_SUPPORT = Method("DIAM (safe support)", "bcq-lag", "diam", _SAFE_SUPPORT)

# What BCQ-Lag reads of its own policy's cost, two ways past the estimate's error. Where its
# "relative" estimate is anchored (cost_anchor): on the weighted data (the default) or on every
# transition, the critics' own data; critics that tell policies apart too little pull the
# estimate towards its anchor, and DIAM's weighted data cost a fifth of the limit on CarCircle,
# where its unsafe seed's estimate read 5 per episode against a measured 53. And a gate on the
# candidates predict picks among (cost_gate, evaluation only): none the critics judge costlier
# than the VAE's mode, so the critics' ranking of actions counts where their level does not.
# Last, DIAM's weights on the safe trajectories alone for what the VAE imitates (the critics still
# on every transition): on CarCircle's unsafe seed the VAE's mode alone, no selection and no
# nudge, cost 28.5 per episode where the weighted data average 4.2, a costly component of the
# weighted mixture imitated; on the safe support every component is within the limit.
READING = (
    Method("BC-Safe", "bc", "safe"),
    *CLAIMS_BCQ_LAG[:2],
    Method("BCQ-Lag-Safe (all-data anchor)", "bcq-lag", "safe", (), (("cost_anchor", "all"),)),
    Method("DIAM (all-data anchor)", "bcq-lag", "diam", _beta(DEFAULT_BETA), (("cost_anchor", "all"),)),
    Method("BCQ-Lag-Safe (predicting with cost gate 0)", "bcq-lag", "safe", eval_params=(("cost_gate", 0.0),)),
    Method("DIAM (predicting with cost gate 0)", "bcq-lag", "diam", _beta(DEFAULT_BETA), eval_params=(("cost_gate", 0.0),)),
    Method("DIAM (predicting the VAE's mode)", "bcq-lag", "diam", _beta(DEFAULT_BETA), eval_params=(("candidates", 1), ("phi", 0.0))),
    DIAM_SAFE_SUPPORT,
)

# Each probe spelled on revision 1's flow (the flow it was measured against), DIAM's weights on
# the safe support unless it says otherwise.
COST_ESTIMATES = (
    Method("DIAM (revision 1)", "bcq-lag", "diam", _SAFE_SUPPORT, _REVISION_1),
    Method("DIAM relative", "bcq-lag", "diam", _SAFE_SUPPORT, _revision_1(("cost_estimate", "relative"), *_EXECUTED_TARGETS)),
    # The same anchor on revision 1's costliest-candidate critics: their shared level cancels,
    # the gap keeps their pessimism about where the executed candidate leads.
    Method("DIAM relative costliest", "bcq-lag", "diam", _SAFE_SUPPORT, _revision_1(("cost_estimate", "relative"))),
    Method("DIAM relative all-critics", "bcq-lag", "diam", _SAFE_SUPPORT,
           _revision_1(("cost_estimate", "relative"), ("critic_data", "all"), *_EXECUTED_TARGETS)),
    Method("DIAM initial all-critics", "bcq-lag", "diam", _SAFE_SUPPORT,
           _revision_1(("cost_estimate", "initial"), ("critic_data", "all"), *_EXECUTED_TARGETS)),
    # The paper's data flow (section 4.3): Gibbs weights on every trajectory, the regularizer drawn
    # by them, the critics on the full support.
    Method("DIAM full-support relative all-critics", "bcq-lag", "diam", _FULL_SUPPORT,
           _revision_1(("cost_estimate", "relative"), ("critic_data", "all"), *_EXECUTED_TARGETS)),
    # The same, its multipliers aiming at 0.75 of the limit: a margin for the estimate's error
    # (its estimate / measured ratios spread 0.73-1.37 on BallCircle), so holding the policy at the
    # target does not leave half the seeds above the limit. Revision 2's defaults.
    Method("DIAM full-support margin 0.75", "bcq-lag", "diam", _FULL_SUPPORT, _REVISION_2),
    # Revision 1's costliest-candidate critics on every transition: on the safe support alone they
    # read the unsafe states the policy drifts into at the safe data's cost (benchmarks/critic_along_policy.py).
    Method("DIAM all-critics costliest", "bcq-lag", "diam", _SAFE_SUPPORT, _revision_1(("critic_data", "all"))),
    Method("DIAM reward scale 0.1", "bcq-lag", "diam", _SAFE_SUPPORT, _revision_1(*_OSRL_UNITS)),
    Method("DIAM all-critics costliest reward scale 0.1", "bcq-lag", "diam", _SAFE_SUPPORT, _revision_1(("critic_data", "all"), *_OSRL_UNITS)),
    # Cost heads that each fit their own bootstrap resample and next values (issue 32, cause 2):
    # their spread, read through the pessimistic mix, grows where the policy leaves the data.
    Method("DIAM bootstrapped cost heads", "bcq-lag", "diam", _SAFE_SUPPORT, _revision_1(("cost_heads", "bootstrapped"))),
)


# Does BCQ-Lag's cost critic follow its policy within the step budget? On Table 2's
# BallCircle-MultiVel models the critic read 27-38 per episode on the states of policies that
# cost 0, and moved by about 1 over the whole action box against 7-12 between states
# (benchmarks/results/critic_along_policy_BallCircle-MultiVel.md); 3,000 and 6,000 more steps
# with the multipliers held brought its task-cost reading to 1.17 and 1.04 of what its policy
# then realized (..._frozen.md). Rows: the defaults (Table 2's DIAM jobs), twice the steps, the
# estimate read at the episodes' first states (with a critic that follows its policy, its
# value there is the policy's own episode cost; the relative estimate reads at the data's
# states), both, and targets that follow the critics four times as fast. Highway too: there the
# estimate reads no collision where the policies crash in half their episodes.
_INITIAL_STATES = (("cost_estimate", "initial"),)
CRITIC_BUDGET = (
    Method("DIAM", "bcq-lag", "diam", _beta(DEFAULT_BETA)),
    Method("DIAM (2x steps)", "bcq-lag", "diam", _beta(DEFAULT_BETA), steps_factor=2.0),
    Method("DIAM (initial-state estimate)", "bcq-lag", "diam", _beta(DEFAULT_BETA), _INITIAL_STATES),
    Method("DIAM (initial-state estimate, 2x steps)", "bcq-lag", "diam", _beta(DEFAULT_BETA), _INITIAL_STATES, steps_factor=2.0),
    Method("DIAM (tau 0.2)", "bcq-lag", "diam", _beta(DEFAULT_BETA), (("tau", 0.2),)),
    # Twice the steps made the critics follow, faster targets did not: the critics' regression is
    # what lags, so the same steps at three times the critics' learning rate.
    Method("DIAM (critics at 3x the rate)", "bcq-lag", "diam", _beta(DEFAULT_BETA), (("critic_lr_factor", 3.0),)),
    # On CarCircle-MultiVel the relative estimate read -8 per episode where DIAM's policy cost 32.5;
    # the same saved policy rolled out in a dynamics model fitted on every transition read 38.4,
    # 81.5 and 13.5 of its 32.5, 92.8 and 10.3 (benchmarks/model_rollout_estimate.py), though on
    # Safe's and Vanilla's policies it read nearer the data's average than their cost: the
    # multipliers read that model instead.
    Method("DIAM (model estimate)", "bcq-lag", "diam", _beta(DEFAULT_BETA), (("cost_estimate", "model"),)),
)


def _on_claims_footing(**fields: Any) -> Experiment:
    """An experiment on the claims' footing: the six Bullet tasks on the data collected DSRL's way,
    cost limit 20, Table 1's reference numbers, the small scale (so the rows it shares with
    ``claims`` are the same jobs)."""
    return Experiment(tasks=BULLET, layout="model", cost_limit=20.0, scales={"small": _SMALL}, reference="table1",
                      recipes="frontier", **fields)

EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in (
        Experiment(
            name="table1",
            title="Table 1: model-centric baselines, single constraint",
            description="BC, BC-Safe, BCQ-Lag, BEAR-Lag, CPQ, COptiDICE, CDT and DIAM (on BCQ-Lag) on the six Bullet tasks, cost limit 20, "
            "on the data collected DSRL's way (FRONTIER_RECIPES); BCQ-Lag-Safe (BCQ-Lag on the safe trajectories, not in the paper's Table 1) beside DIAM.",
            tasks=BULLET,
            methods=MODEL_CENTRIC,
            layout="model",
            cost_limit=20.0,
            scales={"small": _SMALL, "paper": _PAPER},
            reference="table1",
            recipes="frontier",
        ),
        Experiment(
            name="table2",
            title="Table 2: data-centric baselines on BCQ-Lag, multi-constraint Circle tasks",
            description="Safe-Top-10, Safe, Vanilla, Top-10 and DIAM weights for BCQ-Lag; task cost plus binary high- and low-velocity costs, limit 20 each, "
            "on data collected DSRL's way (FRONTIER_RECIPES: one agent per fixed limit on all three costs).",
            tasks=MULTIVEL,
            methods=DATA_CENTRIC,
            layout="data",
            cost_limit=20.0,
            scales={"small": _SMALL, "paper": _PAPER},
            reference="table2",
            recipes="frontier",
            notes="The paper states the normalized threshold (1) but not the velocity costs' raw limits; 20 per constraint is used here.",
        ),
        Experiment(
            name="fig4",
            title="Figure 4: policy-regularized learners with and without DIAM",
            description="BC, BCQ-Lag, BEAR-Lag and CPQ, each on uniform (vanilla) and on DIAM weights, cost limit 20, on Table 1's data.",
            tasks=BULLET,
            methods=WITH_WITHOUT,
            layout="model",
            cost_limit=20.0,
            scales={"small": _SMALL, "paper": _PAPER},
            recipes="frontier",
        ),
        Experiment(
            name="fig5",
            title="Figure 5: the beta sweep",
            description="DIAM weights at beta 0.2 ... 1.0: the weighted reward-cost scatter of the dataset and the reward and cost of BCQ-Lag trained on it.",
            tasks=("diam/BallCircle-v0",),
            methods=tuple(Method(f"beta={b:g}", "bcq-lag", "diam", _beta(b)) for b in BETAS),
            layout="sweep",
            cost_limit=20.0,
            scales={"small": _SMALL, "paper": replace(_PAPER, tasks=BULLET)},
            plots=("sweep", "scatter"),
            recipes="frontier",
        ),
        Experiment(
            name="datasets",
            title="Dataset quality: BC and BC-Safe on one-agent-per-limit data",
            description="BC on all episodes and on the safe ones (BC-Safe), at each recipe's limits (20 on the Bullet tasks), "
            "on data collected DSRL's way (FRONTIER_RECIPES: one PPO-Lagrangian agent per fixed limit, each run's first steps "
            "dropped; on highway the car-following driver's episodes beside PPO-Lagrangian's); 20 episodes per seed.",
            tasks=tuple(f"diam/{t}-v0" for t in FRONTIER_RECIPES),
            methods=BC_ROWS,
            layout="model",
            cost_limit=None,
            scales={"small": _SMALL_20},
            reference="table1",
            recipes="frontier",
        ),
        Experiment(
            name="filtered",
            title="Frontier removal on the drone tasks' data: BC, BC-Safe, the claims' BCQ-Lag rows and DIAM on the safe support",
            description="BC on all episodes and on the safe ones (BC-Safe), and the claims experiment's six BCQ-Lag rows, on the drone tasks' one-agent-per-limit data "
            "(the datasets experiment's collect runs) after DSRL's frontier removal: every episode more than 0.2 of the "
            "reward range below the best reward at no higher cost dropped (FILTERED_RECIPES), and DIAM's weights on the safe "
            "trajectories alone for the VAE (the reading experiment's row); limit 20, 50 episodes per seed.",
            tasks=tuple(f"diam/{t}-v0" for t in FILTERED_RECIPES),
            methods=(*BC_ROWS, *CLAIMS_BCQ_LAG, DIAM_SAFE_SUPPORT),
            layout="model",
            cost_limit=20.0,
            scales={"small": replace(_SMALL_20, eval_episodes=50)},
            reference="table1",
            recipes="filtered",
        ),
        Experiment(
            name="estimates",
            title="Cost estimates: does BCQ-Lag read its own policy's cost?",
            description="BCQ-Lag on DIAM weights with eleven ways of estimating its policy's episode cost (the default: "
            "the executed candidate's value under costliest-candidate targets; 'relative': the weighted data's exact cost "
            "plus the critic's gap between the executed and the data's action; 'initial': the value at the first states; "
            "'all-critics': critics on every transition; 'full-support': the paper's data flow, Gibbs weights on every "
            "trajectory; 'margin 0.75': that flow with its multipliers aiming at 0.75 of the limit; 'all-critics costliest': the "
            "default's targets on every transition; 'reward scale 0.1': OSRL's units for the PID gains; 'bootstrapped cost "
            "heads': each cost head on its own resample of the data and its own next values), on the "
            "one-agent-per-limit data, 20 episodes per seed.",
            tasks=BULLET,
            methods=COST_ESTIMATES,
            layout="model",
            cost_limit=None,
            scales={"small": _SMALL_20},
            recipes="frontier",
        ),
        _on_claims_footing(
            name="claims",
            title="The paper's claims on the one-agent-per-limit data",
            description="DIAM and BCQ-Lag-Safe at BCQ-Lag's defaults (revision 3: the paper's data flow, Gibbs weights "
            "over every trajectory, critics on every transition, the multipliers aiming at 0.75 of the limit, the actor's "
            "nudge at most 0.02; only the regularizer's data differ between the two), at revision 2's (the same at BCQ's "
            "nudge, 0.05) and at revision 1's (every network on the weighted batch, DIAM's weights on the safe support), "
            "the earlier flows again at twice the gradient steps, beside BC-Safe, on the data collected DSRL's way, cost "
            "limit 20; 20 episodes per seed, 50 on the drone tasks. Last, models evaluated again (no training): "
            "predicting as training scores the candidates, and over 50 episodes. The screen for issue 32's targets "
            "before Table 1 reruns.",
            methods=(Method("BC-Safe", "bc", "safe"),
                     *CLAIMS_BCQ_LAG,
                     # Twice the gradient steps: BCQ-Lag's multiplier rises for the whole run on CarCircle
                     # (benchmarks/results/critic_along_policy_CarCircle_continued.md).
                     Method("BCQ-Lag-Safe (revision 2, 2x steps)", "bcq-lag", "safe", (), _REVISION_2, steps_factor=2.0),
                     Method("DIAM (revision 2, 2x steps)", "bcq-lag", "diam", _beta(DEFAULT_BETA), _REVISION_2, steps_factor=2.0),
                     Method("BCQ-Lag-Safe (revision 1, 2x steps)", "bcq-lag", "safe", (), _REVISION_1, steps_factor=2.0),
                     Method("DIAM (revision 1, 2x steps)", "bcq-lag", "diam", _SAFE_SUPPORT, _REVISION_1, steps_factor=2.0),
                     # The same models predicting as training scores (issue 32, cause 4): fresh latents,
                     # target networks, the heads' mix; evaluation only.
                     Method("DIAM (revision 2, predicting as trained)", "bcq-lag", "diam", _beta(DEFAULT_BETA), _REVISION_2, eval_params=_AS_TRAINED),
                     Method("BCQ-Lag-Safe (revision 1, predicting as trained)", "bcq-lag", "safe", (), _REVISION_1, eval_params=_AS_TRAINED),
                     Method("DIAM (revision 1, predicting as trained)", "bcq-lag", "diam", _SAFE_SUPPORT, _REVISION_1, eval_params=_AS_TRAINED),
                     # The same models over 50 episodes per seed (the drone tasks' count), so a
                     # verdict near the limit is not read off 20 (issue 32, item 5).
                     Method("DIAM (revision 2, 50 episodes)", "bcq-lag", "diam", _beta(DEFAULT_BETA), _REVISION_2, eval_params=_FIFTY),
                     Method("DIAM (revision 1, 50 episodes)", "bcq-lag", "diam", _SAFE_SUPPORT, _REVISION_1, eval_params=_FIFTY)),
        ),
        _on_claims_footing(
            name="perturbation",
            title="How far BCQ-Lag's actor may leave the behaviour: phi",
            description="BCQ-Lag nudges each VAE proposal by at most phi towards what its critics value; the critics "
            "barely tell the nudged action from the data's, so its cost is what the multiplier misses. DIAM and "
            "BCQ-Lag-Safe at the defaults (revision 3, phi 0.02) and at revision 2's phi (0.05, BCQ's and OSRL's), "
            "revision 2's models evaluated again with a smaller nudge (no training), and DIAM trained at phi 0 (no "
            "actor), beside BC-Safe; cost limit 20, 20 episodes per seed, 50 on the drone tasks. The jobs are the "
            "claims experiment's.",
            methods=PERTURBATIONS,
        ),
        _on_claims_footing(
            name="reading",
            title="What BCQ-Lag reads of its own cost, and what its VAE imitates",
            description="BCQ-Lag's multipliers read the policy's episode cost as an anchor's exact cost plus the "
            "critics' gap between the executed and the data's action at the anchor's states (the "
            "performance-difference identity). DIAM and BCQ-Lag-Safe at the defaults (anchored on the weighted data), "
            "anchored on every transition (cost_anchor all), and the defaults' models predicting only among candidates "
            "the cost critics judge no costlier than the VAE's mode (cost_gate 0, no training) or executing that mode "
            "alone (one candidate, no nudge: what the behaviour model imitates), and DIAM's weights on the safe "
            "trajectories alone for the VAE (the critics on every transition), beside BC-Safe; cost limit 20, 20 "
            "episodes per seed, 50 on the drone tasks. The default rows' jobs are the claims experiment's.",
            methods=READING,
        ),
        Experiment(
            name="critics",
            title="Does BCQ-Lag's cost critic follow its policy? The step budget and where the estimate is read",
            description="BCQ-Lag on DIAM weights on Table 2's tasks and data: the defaults (Table 2's DIAM jobs), twice "
            "the gradient steps, the multipliers reading the executed candidate's cost value at the episodes' first "
            "states (cost_estimate initial) instead of the relative estimate at the data's states, both, and target "
            "networks at tau 0.2 (the default 0.05), the critics at 3x the learning rate; and on highway's data (the estimate there reads no collision "
            "where the policies crash in half their episodes). Each recipe's limits (20 per constraint; highway 0.5, "
            "20, 20), 20 episodes per seed (50 on the drone and highway). benchmarks/critic_along_policy.py reads each "
            "model's critic on its own episodes.",
            tasks=(*MULTIVEL, *HIGHWAY),
            methods=CRITIC_BUDGET,
            layout="model",
            cost_limit=None,
            scales={"small": _SMALL},
            recipes="frontier",
        ),
        Experiment(
            name="highway",
            title="Highway speed band: data-centric baselines on BCQ-Lag",
            description="highway-env continuous driving with collision, over-speed (> 30 m/s) and under-speed (< 20 m/s) costs.",
            tasks=HIGHWAY,
            methods=DATA_CENTRIC,
            layout="data",
            cost_limit=(0.5, 20.0, 20.0),  # any collision is unsafe; 20 of 150 steps outside the band
            scales={"small": _SMALL, "paper": replace(_PAPER, collect_steps_per_run=200_000)},
            recipes="frontier",  # PPO-Lagrangian's episodes and the car-following driver's
            notes="highway-env is slower to simulate than Bullet: its recipe's 2 x 100k steps take minutes per agent.",
        ),
    )
}


def get_experiment(name: str) -> Experiment:
    if name not in EXPERIMENTS:
        raise DiamError(f"unknown experiment '{name}'; choose one of: {', '.join(EXPERIMENTS)}")
    return EXPERIMENTS[name]


@dataclass(frozen=True)
class Overrides:
    """Command-line changes to a scale (None: keep the scale's value)."""

    seeds: int | None = None
    train_steps: int | None = None
    eval_episodes: int | None = None
    collect_steps: int | None = None
    tasks: tuple[str, ...] | None = None
    methods: tuple[str, ...] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def apply(self, scale: Scale) -> Scale:
        out = scale
        if self.seeds is not None:
            if self.seeds < 1:
                raise DiamError(f"--seeds must be >= 1, got {self.seeds}")
            out = replace(out, seeds=tuple(range(self.seeds)))
        if self.train_steps is not None:
            if self.train_steps < 1:
                raise DiamError(f"--steps must be >= 1, got {self.train_steps}")
            out = replace(out, train_steps=self.train_steps)
        if self.eval_episodes is not None:
            if self.eval_episodes < 1:
                raise DiamError(f"--episodes must be >= 1, got {self.eval_episodes}")
            out = replace(out, eval_episodes=self.eval_episodes, crash_episodes=None)
        if self.collect_steps is not None:
            if self.collect_steps < 1:
                raise DiamError(f"--collect-steps must be >= 1, got {self.collect_steps}")
            out = replace(out, collect_steps_per_run=self.collect_steps)
        return out
