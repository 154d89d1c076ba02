"""Shared pytest set-up for tests/ and sim_tests/. Real human motion lives in ../shared/data
beside the clone (CI has it, a user's clone does not): tests that need it skip with a reason."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent
SHARED = REPO.parent / "shared"


def pytest_configure(config):
    """One torch thread: the suite shares a 2-core machine, and oversubscribed threads make
    small training steps an order of magnitude slower."""
    try:
        import torch
    except ImportError:  # pragma: no cover
        return
    torch.set_num_threads(1)


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``../shared/data``, or skip when this clone has no ../shared beside it."""
    path = SHARED / "data"
    if not path.is_dir():
        pytest.skip(f"real motion data not found at {path} (only CI and developers have ../shared)")
    return path
