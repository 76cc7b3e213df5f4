"""How a job's key spells its settings when defaults change, and how its step reads them back.

A key holds the settings a job runs with. Where a learner's (or a weighting's) default values
change, a key spells every setting against the earlier defaults: the new defaults' jobs get the
keys of the jobs that spelled those values out before (their results stay cached), and a job
asking for the old values keeps its old key. The step fills in the earlier defaults the key
leaves out (:func:`learner_run_params`, :func:`weigh_run_params`), so a key means one thing
whatever today's defaults are.
"""

from __future__ import annotations

import inspect
from typing import Any


def spelled_against(before: dict[str, Any], now: dict[str, Any], given: dict[str, Any]) -> dict[str, Any]:
    """``given`` settings as a job key spells them against earlier defaults ``before``: a setting
    ``before`` names appears where the value the job runs with (given, else today's default in
    ``now``) differs from its earlier default, and only there. So a change of default values
    keeps the key, and the cached result, of every job whose settings it leaves alone: the new
    defaults' jobs are the jobs that spelled those values out before."""
    out = {k: v for k, v in given.items() if k not in before}
    out.update({k: v for k, old in before.items() if (v := given.get(k, now[k])) != old})
    return out


def learner_key_params(algo: str, aparams: dict[str, Any]) -> tuple[dict[str, Any], int]:
    """A train job's learner settings and revision as its key spells them: against the revision
    of the learner's ``defaults_before`` where its latest revision changed default values only."""
    from diam.algos.registry import algorithm_class

    cls = algorithm_class(algo)
    if cls.defaults_before is None:
        return aparams, cls.defaults_revision
    revision, before = cls.defaults_before
    defaults = inspect.signature(cls.__init__).parameters
    return spelled_against(before, {k: defaults[k].default for k in before}, aparams), revision


# DIAM's weigh jobs were keyed while "safe" was its default support: keys spell the support
# against it (diam.weighting.solver.DEFAULT_SUPPORT is "all" since).
WEIGH_KEYED_DEFAULTS = {"diam": {"support": "safe"}}


def weigh_key_params(weighting: str, wparams: dict[str, Any]) -> dict[str, Any]:
    """A weigh job's method settings as its key spells them (see :func:`spelled_against`)."""
    if weighting not in WEIGH_KEYED_DEFAULTS:
        return wparams
    from diam.weighting.solver import DEFAULT_SUPPORT

    return spelled_against(WEIGH_KEYED_DEFAULTS[weighting], {"support": DEFAULT_SUPPORT}, wparams)


def learner_run_params(algo: str, aparams: dict[str, Any]) -> dict[str, Any]:
    """The learner settings a train job's key stands for: the keyed revision's defaults filled in."""
    from diam.algos.registry import algorithm_class

    cls = algorithm_class(algo)
    return aparams if cls.defaults_before is None else {**cls.defaults_before[1], **aparams}


def weigh_run_params(weighting: str, wparams: dict[str, Any]) -> dict[str, Any]:
    """The method settings a weigh job's key stands for."""
    return {**WEIGH_KEYED_DEFAULTS.get(weighting, {}), **wparams}
