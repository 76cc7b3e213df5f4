"""diam: offline safe RL with DIAM trajectory reweighting.

The learners are importable from the top, as SB3's are (``from diam import BCQLag``); they load
on first use, so ``import diam`` stays light. ``import diam`` also makes every task id work in
``gym.make("diam/BallCircle-v0")``: the ids are registered as soon as gymnasium is imported,
before or after diam, without diam importing gymnasium itself (the CLI never pays for it).
"""

import importlib.util as _importlib_util
import sys as _sys

__version__ = "0.1.0"

# The public names, as in SB3's top level (``dir(diam)`` lists them).
__all__ = ["BC", "BCQLag", "BEARLag", "CDT", "COptiDICE", "CPQ", "PPOLag", "__version__"]


def __getattr__(name: str):
    import importlib

    algos = importlib.import_module("diam.algos")  # not `from diam import algos`: that calls back here
    if name in algos.__all__:
        return getattr(algos, name)
    raise AttributeError(f"module 'diam' has no attribute '{name}'")


def __dir__() -> list[str]:
    return sorted({n for n in globals() if not n.startswith("_")} | set(__all__))


def _register_tasks() -> None:
    wrappers = _sys.modules.get("diam.wrappers")
    if wrappers is not None and not hasattr(wrappers, "ensure_registered"):
        return  # diam.wrappers is importing gymnasium itself, and registers once it is done
    from diam.wrappers import ensure_registered

    ensure_registered()


class _RegisterWithGymnasium:
    """A ``sys.meta_path`` finder (duck-typed: importlib.abc costs a tenth of a second to import) that
    registers diam's ids right after ``import gymnasium`` runs, then leaves ``sys.meta_path``."""

    def find_spec(self, name, path=None, target=None):
        if name != "gymnasium":
            return None
        _sys.meta_path.remove(self)
        spec = _importlib_util.find_spec(name)
        if spec is None or spec.loader is None or not hasattr(spec.loader, "exec_module"):
            return spec
        run = spec.loader.exec_module

        def exec_module(module):
            run(module)
            _register_tasks()

        spec.loader.exec_module = exec_module
        return spec


if "gymnasium" in _sys.modules:
    _register_tasks()
elif not any(isinstance(f, _RegisterWithGymnasium) for f in _sys.meta_path):
    _sys.meta_path.insert(0, _RegisterWithGymnasium())
