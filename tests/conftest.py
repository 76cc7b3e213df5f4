"""Shared fixtures: small real datasets built in a temp folder (the builders live in tests/helpers.py)."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "1")

from tests.helpers import make_ball_dataset, make_random_dataset  # noqa: E402  (after the thread limit)


@pytest.fixture
def ball_dataset():
    return make_ball_dataset()


@pytest.fixture
def random_dataset():
    return make_random_dataset()
