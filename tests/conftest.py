"""Shared fixtures: the read-only sample data in ../shared/data and a Chromium finder."""

from __future__ import annotations

import os

# Small dense linear algebra (model fits, splines) is 10-30x slower with OpenBLAS threads on a
# loaded 2-core machine; numba kernels choose their own threads per call.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
import shutil
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("SOFTGEL_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path to ../shared/data; skips the test, with a message, where it is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"sample data folder {SHARED_DATA} is absent (set SOFTGEL_SHARED_DATA)")
    return SHARED_DATA


@pytest.fixture(scope="session")
def bulk_water_dir(shared_data) -> Path:
    d = shared_data / "bulk_water"
    if not (d / "bulk_water_000.png").exists():
        pytest.skip(f"{d} has no bulk_water frames")
    return d


@pytest.fixture(scope="session")
def chromium_binary() -> str:
    """Path of a headless-capable Chromium; skips where none is installed."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    pytest.skip("no Chromium binary on PATH (Debian package 'chromium'); report rendering untested")
