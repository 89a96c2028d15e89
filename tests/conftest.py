"""Fixtures shared by every test; helpers to import live in ``tests/support``."""

from pathlib import Path

import pytest
from support import ASSETS


@pytest.fixture
def assets() -> Path:
    return ASSETS
