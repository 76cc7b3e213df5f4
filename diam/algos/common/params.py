"""Hyperparameter rules, declared by each learner next to its constructor (``param_rules``), and
the one validator that applies them: `diam train --param`, `--config`, the bench and a Python
constructor call all go through :func:`check_params`.

A parameter without a rule is checked by its default's type alone (a number must be a finite
number, an int an integer, a bool a bool); no rule is guessed from a parameter's name.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass
from typing import Any, Mapping

from diam import checks
from diam.errors import DiamError

# Constructor arguments the settings themselves supply (not hyperparameters).
RESERVED_PARAMS = {"self", "policy", "env", "dataset", "weights", "cost_limit", "seed", "device", "torch_threads",
                   "precision", "tensorboard_log", "verbose", "_init_setup_model"}


@dataclass(frozen=True)
class Rule:
    """A number in [low, high] (either end open, or absent), an integer if ``integer``, one of
    ``words`` (strings it may also be, such as 'auto'), or None if ``optional``; or, with
    ``choices``, one of those strings."""

    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    integer: bool = False
    words: tuple[str, ...] = ()
    choices: tuple[str, ...] = ()
    optional: bool = False

    def check(self, value: Any, what: str) -> Any:
        if value is None and self.optional:
            return None
        if self.choices:
            if not isinstance(value, str) or value not in self.choices:
                raise DiamError(f"{what} must be one of {', '.join(repr(c) for c in self.choices)}, got {value!r}")
            return value
        if isinstance(value, str) and value in self.words:
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            also = "".join(f" or '{w}'" for w in self.words)
            raise DiamError(f"{what} must be a number{also}, got {value!r}")
        if self.integer:
            return checks.integer(value, what, minimum=None if self.low is None else int(self.low),
                                  maximum=None if self.high is None else int(self.high))
        return checks.finite_float(value, what, self.low, self.high, low_open=self.low_open, high_open=self.high_open)

    def __or__(self, other: "Rule") -> "Rule":
        """``COUNT | OPTIONAL``: the same rule, None allowed too."""
        return Rule(self.low, self.high, self.low_open, self.high_open, self.integer, self.words + other.words,
                    self.choices, self.optional or other.optional)


UNIT = Rule(0.0, 1.0)  # discounts, mixing rates
POSITIVE = Rule(0.0, low_open=True)
NONNEGATIVE = Rule(0.0)
ANY = Rule()  # any finite number (log-scale bounds, entropy and return targets)
COUNT = Rule(1, integer=True)
STEPS = Rule(0, integer=True)
# Rows (CDT: sequences) per gradient step. The learners sample with replacement, so any size runs,
# but the papers' batches are 32 to 2048 and a step holds a few tensors of batch x width floats:
# 2^16 is 32x the largest and a few hundred MB a tensor in 256-wide networks, where
# batch_size=1e12 was a MemoryError (a 14.6 TiB draw) after the log folder was made.
BATCH = Rule(1, 2**16, integer=True)
OPTIONAL = Rule(optional=True)


def choice(*options: str) -> Rule:
    return Rule(choices=options)


def _defaults(cls: type) -> dict[str, Any]:
    sig = inspect.signature(cls.__init__).parameters
    return {k: (None if p.default is inspect.Parameter.empty else p.default) for k, p in sig.items()
            if k not in RESERVED_PARAMS and p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)}


def check_params(cls: type, params: Mapping[str, Any], name: str | None = None) -> dict[str, Any]:
    """``params`` checked against learner ``cls``: a known constructor argument, its declared rule
    (``cls.param_rules``) or its default's type. Returns them in normal form (an integral float
    for an int, for one)."""
    name = name or cls.__name__
    known = _defaults(cls)
    rules: Mapping[str, Rule] = getattr(cls, "param_rules", {})
    out: dict[str, Any] = {}
    for key, value in params.items():
        what = f"{name} parameter {key}"
        if key not in known:
            raise DiamError(f"unknown parameter '{key}' for {name}; known: {', '.join(sorted(known))}")
        default = known[key]
        if key == "policy_kwargs":
            if value is not None and not isinstance(value, Mapping):
                raise DiamError(f"policy_kwargs must be a mapping, got {value!r}")
            out[key] = None if value is None else dict(value)
        elif key == "learning_rate" or key.endswith("_learning_rate"):
            out[key] = checks.learning_rate(value, what) if key == "learning_rate" else checks.rate(value, what)
        elif key == "pid":
            out[key] = checks.pid_gains(value, what)
        elif key in rules:
            out[key] = rules[key].check(value, what)
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise DiamError(f"{what} must be true or false, got {value!r}")
            out[key] = value
        elif isinstance(default, (int, float)):
            out[key] = Rule(integer=isinstance(default, int)).check(value, what)
        else:
            out[key] = value  # lists and strings without a rule: the learner reads them as given
    return out


def check_args(cls: type, local_vars: Mapping[str, Any]) -> dict[str, Any]:
    """A constructor's own hyperparameters checked by the same rules, called first thing in
    ``__init__`` with its ``locals()``: a Python call is refused exactly as `--param` is."""
    known = _defaults(cls)
    this = local_vars.get("self")  # messages name the learner built, not the class whose __init__ checks
    return check_params(cls, {k: v for k, v in local_vars.items() if k in known}, type(this).__name__ if this is not None else None)
