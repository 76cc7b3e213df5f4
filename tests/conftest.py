"""Shared fixtures: small real datasets built in a temp folder (the builders live in tests/helpers.py)."""

from __future__ import annotations

import os
import sys

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")
# The project does not byte-compile at install (it made every `uv run` slow), so where
# PYTHONDONTWRITEBYTECODE is set the suite writes bytecode itself, for this process and the
# subprocesses it starts: torch is then compiled once per fresh environment, not per process.
sys.dont_write_bytecode = False
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)

from tests.helpers import make_ball_dataset, make_random_dataset  # noqa: E402  (after the thread limit)


@pytest.fixture
def ball_dataset():
    return make_ball_dataset()


@pytest.fixture
def random_dataset():
    return make_random_dataset()
