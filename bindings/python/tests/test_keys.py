"""teleop_protocol.keys: the key layout of protocol::keys, with rig validation."""

import pytest

import teleop_protocol as tp
from teleop_protocol import keys


def test_every_key_of_the_layout_table():
    rig = "bench-1"
    assert keys.setpoint(rig) == "teleop/bench-1/master/setpoint"
    assert keys.slave_state(rig) == "teleop/bench-1/slave/state"
    assert keys.master_heartbeat(rig) == "teleop/bench-1/master/heartbeat"
    assert keys.slave_heartbeat(rig) == "teleop/bench-1/slave/heartbeat"
    assert keys.heartbeat(rig, "master") == keys.master_heartbeat(rig)
    assert keys.heartbeat(rig, "slave") == keys.slave_heartbeat(rig)
    assert keys.operator_command(rig) == "teleop/bench-1/operator/command"
    assert keys.device_joint_state(rig) == "teleop/bench-1/master/device/joint_state"
    assert keys.device_torque(rig) == "teleop/bench-1/master/device/torque"
    assert keys.robot_joint_state(rig) == "teleop/bench-1/slave/robot/joint_state"
    assert keys.robot_command(rig) == "teleop/bench-1/slave/robot/command"
    assert keys.alive_master(rig) == "teleop/bench-1/alive/master"
    assert keys.alive_slave(rig) == "teleop/bench-1/alive/slave"
    assert keys.alive(rig, "slave") == keys.alive_slave(rig)
    assert keys.alive_any(rig) == "teleop/bench-1/alive/*"
    assert keys.link_health(rig, "master") == "teleop/bench-1/health/master"
    assert keys.link_health(rig, "slave") == "teleop/bench-1/health/slave"
    assert keys.link_health_any(rig) == "teleop/bench-1/health/*"
    assert keys.link_traffic(rig, "master") == "teleop/bench-1/traffic/master"
    assert keys.link_traffic_any(rig) == "teleop/bench-1/traffic/*"
    assert keys.ALIVE_ALL_RIGS == "teleop/*/alive/*"
    assert keys.ROOT == "teleop" and keys.DEFAULT_RIG == "default"


def test_topics_cover_every_kind_once_per_key():
    topics = keys.topics("r")
    assert len(topics) == 15
    assert len({k for k, _ in topics}) == len(topics)
    assert all(k.startswith("teleop/r/") for k, _ in topics)
    kinds = {kind for _, kind in topics}
    assert kinds - {None} == set(tp.MESSAGE_KINDS)
    assert dict(topics)[keys.device_torque("r")] == "device_torque"
    assert dict(topics)[keys.alive_master("r")] is None


@pytest.mark.parametrize(
    "bad", ["", "a/b", "a*", "$x", "a#", "?", "a b", "a\tb", "a\nb", "a\x7f", "@admin", "x" * 65]
)
def test_invalid_rig_names_raise_value_error(bad):
    with pytest.raises(ValueError, match="invalid rig name"):
        keys.setpoint(bad)
    with pytest.raises(ValueError):
        keys.validate_rig(bad)
    with pytest.raises(ValueError):
        keys.link_health(bad, "master")
    with pytest.raises(ValueError):
        keys.topics(bad)


def test_valid_rig_names():
    assert keys.validate_rig("x" * keys.MAX_RIG_LEN) == "x" * 64
    assert keys.validate_rig("lab-a_2") == "lab-a_2"
    assert keys.setpoint("é") == "teleop/é/master/setpoint"


def test_rig_error_says_why():
    with pytest.raises(ValueError, match="forbidden character '/' at byte 2"):
        keys.setpoint("é/")
    with pytest.raises(ValueError, match="must not start with '@'"):
        keys.setpoint("@x")


def test_unknown_role_is_a_value_error():
    with pytest.raises(ValueError, match="unknown station role"):
        keys.heartbeat("r", "operator")
    with pytest.raises(TypeError):
        keys.heartbeat("r", 1)


def test_subscription():
    key = keys.setpoint("default")
    assert keys.subscription(key) == "*/default/master/setpoint"
    assert keys.is_subscribed_key(key, "teleop/default/master/setpoint")
    assert not keys.is_subscribed_key(key, "other/default/master/setpoint")
