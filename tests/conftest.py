"""Shared test set-up: keep every test on one thread so the suite behaves the same on 2 cores."""

import pytest

from ultrasodm.utils import set_threads


@pytest.fixture(autouse=True, scope="session")
def _one_thread():
    set_threads(1)
