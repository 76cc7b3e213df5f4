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
