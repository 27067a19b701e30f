"""Shared pytest fixtures: paths to the repo and to ../shared (the spec, golden cases, real data)."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
GOLDEN_DIR = SHARED / "spec" / "navsim_golden"
SCENARIONET_DIR = SHARED / "data" / "scenarionet_nuscenes_mini"


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def golden_dir() -> Path:
    if not GOLDEN_DIR.is_dir():
        pytest.fail(f"golden cases not found at {GOLDEN_DIR}: ../shared must sit beside the checkout")
    return GOLDEN_DIR


@pytest.fixture(scope="session")
def scenarionet_dir() -> Path:
    if not SCENARIONET_DIR.is_dir():
        pytest.fail(f"ScenarioNet files not found at {SCENARIONET_DIR}: ../shared must sit beside the checkout")
    return SCENARIONET_DIR
