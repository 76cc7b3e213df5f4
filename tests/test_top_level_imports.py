"""SB3-style imports: every learner from `diam` and `diam.algos`, without torch until it is used."""

import subprocess
import sys

import pytest

LEARNERS = ["PPOLag", "BC", "BCQLag", "BEARLag", "CPQ", "COptiDICE", "CDT"]


@pytest.mark.parametrize("name", LEARNERS)
def test_every_learner_imports_from_the_top(name):
    import diam
    import diam.algos
    from stable_baselines3.common.base_class import BaseAlgorithm

    cls = getattr(diam.algos, name)
    assert getattr(diam, name) is cls
    assert issubclass(cls, BaseAlgorithm)


def test_importing_the_package_does_not_import_torch():
    code = "import sys, diam, diam.algos; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_unknown_name_is_an_attribute_error():
    import diam

    with pytest.raises(AttributeError, match="NoSuchLearner"):
        diam.NoSuchLearner  # noqa: B018


@pytest.mark.parametrize("order", ["import diam\nimport gymnasium as gym", "import gymnasium as gym\nimport diam",
                                   "import diam.wrappers\nimport gymnasium as gym",
                                   "import diam.bench.steps, diam.pipeline\nfrom diam.wrappers import make_env\nimport gymnasium as gym"])
def test_gym_make_works_after_import_diam_in_either_order(order):
    """`import diam` registers every id once gymnasium is imported, before or after it, and does
    not import gymnasium itself (so the CLI's start-up does not pay for it)."""
    code = (f"import sys\n{order}\n"
            "ids = [i for i in gym.registry if i.startswith('diam/')]\n"
            "env = gym.make('diam/BallCircle-v0')\n"
            "obs, info = env.reset(seed=0)\n"
            "print(len(ids), obs.shape[0], len(info['costs']), float(info['costs'].sum()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert int(out[0]) >= 14 and out[1:] == ["8", "1", "0.0"]
    alone = subprocess.run([sys.executable, "-c", "import sys, diam; print('gymnasium' in sys.modules, set(diam.__all__) <= set(dir(diam)), "
                            "sorted(n for n in diam.__all__ if n[0].isupper()) == sorted(" + repr(LEARNERS) + "))"], capture_output=True, text=True, check=True)
    assert alone.stdout.split() == ["False", "True", "True"]


def test_help_of_every_command_imports_nothing_heavy():
    """`diam <command> --help` loads typer and rich only (start-up is what a user waits for on every
    call): numpy, torch, h5py, gymnasium, matplotlib and the bench/pipeline packages load when a
    command runs, and rich's markdown and traceback modules (typer imports them for features diam
    turns off, diam/cli/help_imports.py) not at all."""
    commands = ["", "demo", "tasks", "collect", "drive", "data", "data info", "data filter", "weigh", "train", "eval", "plot", "bench"]
    code = ("import sys, runpy\n"
            "from diam.cli.app import app\n"
            "heavy = ('numpy', 'torch', 'h5py', 'gymnasium', 'matplotlib', 'diam.bench', 'diam.pipeline',\n"
            "         'rich.markdown', 'markdown_it', 'rich.traceback', 'pygments')\n"
            "for cmd in " + repr(commands) + ":\n"
            "    try:\n"
            "        app(cmd.split() + ['--help'], prog_name='diam')\n"
            "    except SystemExit as exc:\n"
            "        assert exc.code == 0, (cmd, exc.code)\n"
            "print(sorted(m for m in heavy if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]"


def test_typers_deferred_rich_classes_load_the_real_ones_when_used():
    """The stand-ins typer.rich_utils holds for Markdown and Traceback build the real objects, and
    rich.markdown imports as the real module afterwards (nothing of rich is left patched)."""
    code = ("import sys\n"
            "from diam.cli.help_imports import import_typer_rich_utils\n"
            "utils = import_typer_rich_utils()\n"
            "before = 'rich.markdown' in sys.modules\n"
            "md = utils.Markdown('# title')\n"
            "import rich.markdown, rich.traceback\n"
            "try:\n"
            "    1 / 0\n"
            "except ZeroDivisionError as exc:\n"
            "    tb = utils.Traceback.from_exception(type(exc), exc, exc.__traceback__)\n"
            "print(before, type(md) is rich.markdown.Markdown, isinstance(tb, rich.traceback.Traceback),\n"
            "      utils._make_rich_text(text='*x*', markup_mode='markdown').__class__ is rich.markdown.Markdown)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "True", "True", "True"]


@pytest.mark.parametrize("user_value", [None, "3"])
def test_the_cli_runs_numpy_blas_on_one_thread_unless_told(user_value):
    """The CLI's default (diam/cli/__init__.py), read by OpenBLAS when numpy loads, after the CLI
    package; the library alone leaves the environment as it is."""
    import os

    env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
    if user_value is not None:
        env["OPENBLAS_NUM_THREADS"] = user_value
    code = ("import os, sys, diam; lib = os.environ.get('OPENBLAS_NUM_THREADS'); import diam.cli; "
            "print(lib, os.environ['OPENBLAS_NUM_THREADS'], 'numpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout.split()
    assert out == [str(user_value), user_value or "1", "False"]
