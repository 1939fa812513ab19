"""Shared test fixtures.

Several engineers add fixtures here; append new ones, do not remove others.
"""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "data" / "real"


@pytest.fixture
def repo_root():
    """The repository root (a :class:`pathlib.Path`)."""
    return REPO


@pytest.fixture
def real_data():
    """``../shared/data/real`` next to the repository; the test is skipped without it."""
    if not REAL.is_dir():
        pytest.skip(f"real recordings not present at {REAL}")
    return REAL


@pytest.fixture
def write_file(tmp_path):
    """``write_file(name, text_or_bytes)`` writes a file under ``tmp_path`` and returns its path."""

    def write(name, content):
        p = tmp_path / name
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            p.write_bytes(content)
        else:
            p.write_text(content, encoding="utf-8", newline="")
        return p

    return write
