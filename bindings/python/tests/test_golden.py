"""The golden vectors of protocol/tests/golden_v2.json, as the Rust tests read them.

wire_format.rs checks that each vector's `message` is the Rust sample of the same name and
that the sample encodes to `hex`; here the same vectors must decode in Python to that message
and encode back to the same bytes.
"""

import pytest

import teleop_protocol as tp


def test_file_is_this_protocol_version(golden):
    assert golden["version"] == tp.PROTOCOL_VERSION == 2


def test_every_kind_has_a_vector(golden):
    kinds = {v["kind"] for v in golden["vectors"]}
    assert kinds == set(tp.MESSAGE_KINDS)
    names = [v["name"] for v in golden["vectors"]]
    assert len(names) == len(set(names))


def test_every_vector_decodes_to_its_message_and_back(golden):
    for v in golden["vectors"]:
        data = bytes.fromhex(v["hex"])
        m = tp.decode(data)
        cls = tp.MESSAGE_CLASSES[v["kind"]]
        assert type(m) is cls, v["name"]
        assert m.KIND == v["kind"]
        assert data[0] == tp.PROTOCOL_VERSION and data[1] == cls.TAG, v["name"]
        # The whole message, in serde form, as the Rust sample serialises.
        assert m.to_dict() == v["message"], v["name"]
        # Re-encoding gives the same bytes.
        assert tp.encode(m) == data, v["name"]
        assert m.encode() == data, v["name"]
        # So does the message built from its description.
        assert cls.from_dict(v["message"]) == m, v["name"]
        assert cls(**v["message"]).encode() == data, v["name"]
        # decode_as by name and by class.
        assert tp.decode_as(v["kind"], data) == m
        assert tp.decode_as(cls, data) == m


def test_fields_spot_check(golden):
    """Each property reads the field the description names."""
    for v in golden["vectors"]:
        m = tp.decode(bytes.fromhex(v["hex"]))
        for field, value in v["message"].items():
            assert getattr(m, field) == value, (v["name"], field)
    by_name = {v["name"]: tp.decode(bytes.fromhex(v["hex"])) for v in golden["vectors"]}
    sp = by_name["setpoint"]
    assert sp.position_m == [0.3, -0.125]
    assert sp.master_state == "enabled" and sp.engaged and not sp.clutch
    hold = by_name["slave_state_hold"]
    assert hold.fault == "stale_setpoint" and hold.state == "hold"
    assert hold.session == 2**64 - 1 and hold.q_rad == []
    assert hold.manipulability == {"m00": 1.0, "m01": 0.0, "m11": 1.0}
    assert by_name["heartbeat_slave_fault"].fault == "tracking_error"
    assert by_name["cmd_law_none"].command == {"set_null_space_law": "none"}
    assert by_name["cmd_clutch_release"].command == "clutch_release"
    assert by_name["device_joint_state"].q_rad == [0.25, 0.5, -0.75, 1.0]
    assert by_name["device_torque"].enabled is False
    assert by_name["link_health_noisy"].too_noisy is True
    assert by_name["joint_command"].qd_radps == [0.0, 0.125, -2.0]
    assert by_name["link_traffic_master"].rtt_max_us == 2400


def test_every_command_has_a_vector(golden):
    seen = set()
    for v in golden["vectors"]:
        if v["kind"] == "operator_command":
            c = v["message"]["command"]
            seen.add(c if isinstance(c, str) else f"law:{c['set_null_space_law']}")
    expected = {c for c in tp.OPERATOR_COMMANDS if c != "set_null_space_law"}
    expected |= {f"law:{law}" for law in tp.NULL_SPACE_LAWS}
    assert seen == expected


def test_version_1_vectors_are_refused_whole(golden):
    v1 = golden["version_1"]["vectors"]
    assert len(v1) == len(golden["vectors"])
    for v in v1:
        data = bytes.fromhex(v["hex"])
        with pytest.raises(tp.DecodeError) as e:
            tp.decode(data)
        assert e.value.reason == "unsupported_version", v["name"]
        assert e.value.details == {"found": 1, "supported": 2}
        assert str(e.value) == "unsupported protocol version 1 (this build speaks 2)"


def test_every_truncation_of_a_vector_is_refused(golden):
    for v in golden["vectors"]:
        data = bytes.fromhex(v["hex"])
        for n in range(len(data)):
            with pytest.raises(tp.DecodeError) as e:
                tp.decode(data[:n])
            assert e.value.reason in ("truncated", "malformed"), (v["name"], n)
        with pytest.raises(tp.DecodeError) as e:
            tp.decode(data + b"\x00")
        assert e.value.reason == "trailing_bytes"
        assert e.value.details == {"extra": 1}
