"""Fixtures shared by the test modules (stand-in data lives in :mod:`tests.stand_ins`)."""
from __future__ import annotations

import pytest

from tests.stand_ins import student_demonstrations


@pytest.fixture(scope="module")
def demos():
    """Synthetic student demonstrations: two tasks, two delays, six trials each."""
    return student_demonstrations()
