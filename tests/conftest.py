"""Shared fixtures. Real data lives beside the project in ../shared/realdata (never in the repo)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

ROOT = Path(__file__).resolve().parents[1]
REALDATA = Path(os.environ.get("WATERSEG_REALDATA", ROOT.parent / "shared" / "realdata"))

settings.register_profile("ci", max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("dev", max_examples=30, deadline=None)
settings.load_profile("ci" if os.environ.get("CI") else "dev")


def realdata_path(*parts: str) -> Path:
    """Path inside ../shared/realdata, skipping the test with a clear reason when it is absent."""
    path = REALDATA.joinpath(*parts)
    if not path.exists():
        pytest.skip(
            f"real data not available: {path} is absent (it lives in ../shared/realdata beside the repo)"
        )
    return path


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)
