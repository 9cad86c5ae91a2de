"""Shared fixtures: the third-party Radish data set beside the checkout."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

RADISH = Path(__file__).resolve().parents[1].parent / "shared" / "datasets" / "radish"
RADISH_MISSING = (
    "../shared/datasets/radish not found (third-party Radish data, see CONTRIBUTING.md)"
)


@pytest.fixture(scope="session")
def radish() -> Path:
    """Folder of the Radish data sets; skipped when absent, but a failure on CI."""
    if not RADISH.is_dir():
        if os.environ.get("CI") == "true":
            pytest.fail(RADISH_MISSING)
        pytest.skip(RADISH_MISSING)
    return RADISH
