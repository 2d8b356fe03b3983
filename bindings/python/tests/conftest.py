"""Shared paths and helpers of the teleop_protocol tests."""

import json
import os
from pathlib import Path

import pytest

#: The repository's root (bindings/python/tests -> the root).
REPO_ROOT = Path(__file__).resolve().parents[3]

#: The golden vectors shared with protocol/tests/wire_format.rs.
GOLDEN_PATH = REPO_ROOT / "protocol" / "tests" / "golden_v2.json"


@pytest.fixture(scope="session")
def golden():
    """The parsed golden vectors file."""
    with open(GOLDEN_PATH, encoding="utf-8") as f:
        return json.load(f)


def bin_dir() -> Path:
    """Where the station binaries are: $TELEOP_BIN_DIR, default <repo>/target/release."""
    env = os.environ.get("TELEOP_BIN_DIR")
    return Path(env) if env else REPO_ROOT / "target" / "release"
