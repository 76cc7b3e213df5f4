"""Name -> learner class, imported lazily so `diam --help` stays fast."""

from __future__ import annotations

import importlib

from diam.errors import DiamError

# Learner classes by name. "bc-safe" is not one: it is BC on the Safe weights (paper Table 1),
# a preset of diam.pipeline.TrainSettings; its row name stays in DISPLAY_NAMES.
ALGORITHMS: dict[str, str] = {
    "bc": "diam.algos.bc:BC",
    "bcq-lag": "diam.algos.bcq_lag:BCQLag",
    "bear-lag": "diam.algos.bear_lag:BEARLag",
    "cpq": "diam.algos.cpq:CPQ",
    "coptidice": "diam.algos.coptidice:COptiDICE",
    "cdt": "diam.algos.cdt:CDT",
}

# How tables and logs name each learner (the paper's spelling).
DISPLAY_NAMES: dict[str, str] = {
    "bc": "BC",
    "bc-safe": "BC-Safe",
    "bcq-lag": "BCQ-Lag",
    "bear-lag": "BEAR-Lag",
    "cpq": "CPQ",
    "coptidice": "COptiDICE",
    "cdt": "CDT",
}


def algorithm_class(name: str) -> type:
    """The class behind an algorithm name, or a one-line error listing the known names."""
    key = name.lower()
    if key not in ALGORITHMS:
        raise DiamError(f"unknown algorithm '{name}'; choose one of: {', '.join(ALGORITHMS)}")
    module, attr = ALGORITHMS[key].split(":")
    try:
        return getattr(importlib.import_module(module), attr)
    except (ImportError, AttributeError) as exc:
        raise DiamError(f"algorithm '{name}' is not available in this build ({exc})") from None


def class_to_name(cls: type) -> str:
    """The registry name of a learner class (the first that matches)."""
    target = f"{cls.__module__.rsplit('.', 1)[0]}:{cls.__name__}"
    for key, path in ALGORITHMS.items():
        if path == target or path.split(":")[1] == cls.__name__:
            return key
    raise DiamError(f"{cls.__name__} is not a registered diam learner")
