"""Shared fixtures: where the bridge's binaries are, and the golden vectors it writes.

The binaries come from `cargo build --release -p teleop-ros-bridge --bins --examples`; set
TELEOP_ROS_BRIDGE_BIN / TELEOP_FEED_RIG_BIN, or CARGO_TARGET_DIR, if they are not in the
repository's target/release.
"""

import json
import os
import pathlib
import subprocess

import pytest

from rosbags.typesys import Stores, get_typestore

REPO = pathlib.Path(__file__).resolve().parents[4]


def target_release() -> pathlib.Path:
    return pathlib.Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target")) / "release"


def binary(env: str, rel: str) -> pathlib.Path:
    path = pathlib.Path(os.environ.get(env, target_release() / rel))
    if not path.is_file():
        pytest.fail(f"{path} missing: build it first (see tests/python/README.md) or set {env}")
    return path


@pytest.fixture(scope="session")
def bridge_bin() -> pathlib.Path:
    return binary("TELEOP_ROS_BRIDGE_BIN", "teleop-ros-bridge")


@pytest.fixture(scope="session")
def feed_bin() -> pathlib.Path:
    return binary("TELEOP_FEED_RIG_BIN", "examples/feed_rig")


@pytest.fixture(scope="session")
def typestore():
    return get_typestore(Stores.ROS2_JAZZY)


@pytest.fixture(scope="session")
def golden(bridge_bin, tmp_path_factory) -> dict:
    out = tmp_path_factory.mktemp("golden")
    subprocess.run([str(bridge_bin), "--dump-golden", str(out)], check=True, timeout=60)
    return json.loads((out / "golden.json").read_text())


def to_plain(msg):
    """A rosbags message (dataclass, numpy arrays) as plain dicts, lists and numbers."""
    if hasattr(msg, "__dataclass_fields__"):
        return {
            k: to_plain(getattr(msg, k))
            for k in msg.__dataclass_fields__
            if k != "__msgtype__"
        }
    if hasattr(msg, "tolist"):
        return msg.tolist()
    if isinstance(msg, (list, tuple)):
        return [to_plain(v) for v in msg]
    return msg
