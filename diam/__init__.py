"""diam: offline safe RL with DIAM trajectory reweighting.

The learners are importable from the top, as SB3's are (``from diam import BCQLag``); they load
on first use, so ``import diam`` stays light.
"""

__version__ = "0.1.0"


def __getattr__(name: str):
    import importlib

    algos = importlib.import_module("diam.algos")  # not `from diam import algos`: that calls back here
    if name in algos.__all__:
        return getattr(algos, name)
    raise AttributeError(f"module 'diam' has no attribute '{name}'")
