"""Round trips and errors of every message kind, through the Rust encoder and decoder."""

import copy
import math
import pickle
import random
import struct

import pytest

import teleop_protocol as tp
from teleop_protocol import (
    Command,
    DecodeError,
    DeviceJointState,
    DeviceTorque,
    EncodeError,
    Heartbeat,
    JointCommand,
    LinkHealth,
    LinkTraffic,
    Setpoint,
    SlaveState,
)

T = 1_750_000_000_000_000_000


def samples():
    """One message of every kind (and more than one where a kind has variants)."""
    return [
        Setpoint(3, T, [0.31, -0.02], [0.0, 0.01], True, False, "aligning", 77),
        Setpoint(
            seq=1, sent_ns=0, position_m=(1, 2), velocity_mps=[0.5, -0.5], engaged=False,
            clutch=True, master_state="disabled", session=1,
        ),
        SlaveState(
            9, T, [0.1, 0.2], [0.0, -0.3], [0.3, 0.1], {"m00": 2.0, "m01": 0.5, "m11": 1.0},
            "hold", 8, "link_lost", 5, 77,
        ),
        SlaveState(1, 1, [], [], [0.0, 0.0], (1.0, 0.0, 1.0), "enabled", 0, None, 5, 0),
        Heartbeat("master", 1, T, "enabled", None),
        Heartbeat("slave", 2**40, 0, "fault", "session_refused"),
        *[Command(9, i + 1, T, c) for i, c in enumerate(tp.OPERATOR_COMMANDS[:-1])],
        *[Command(9, 10, T, {"set_null_space_law": law}) for law in tp.NULL_SPACE_LAWS],
        DeviceJointState(1, T, [0.0] * 8, [1e-9] * 8),
        DeviceTorque(2, T, [0.5, -0.5, 0.0, 2.0], True),
        LinkHealth("master", 1, T, 20000, 20000, 20000, 0, 0, False, 0, 0, 0),
        LinkHealth("slave", 2, T, 10, 20, 30, 1, 2, True, 5, 5, 2**64 - 1),
        JointCommand(1, T, [0.5, -0.25], [0.0, 0.1], True),
        JointCommand(2, T, [], [], False),
        LinkTraffic("master", 1, T, 10, 0, 0, 0, 0, 0, 0),
        LinkTraffic("slave", 1, T, 10, 1, 3, 100, 100, 50, 2**32 - 1),
    ]


@pytest.mark.parametrize("m", samples(), ids=repr)
def test_round_trip(m):
    data = tp.encode(m)
    assert isinstance(data, bytes)
    assert data[0] == tp.PROTOCOL_VERSION and data[1] == type(m).TAG
    assert len(data) <= tp.MAX_MESSAGE_LEN
    back = tp.decode(data)
    assert back == m and type(back) is type(m)
    assert tp.decode_as(m.KIND, data) == m
    assert tp.decode_as(type(m), data) == m
    assert tp.decode(bytearray(data)) == m
    assert tp.decode(memoryview(data)) == m
    # The dict form builds the same message, which encodes to the same bytes.
    d = m.to_dict()
    assert list(d) == list(type(m).__text_signature__.strip("()").split(", "))
    assert type(m).from_dict(d) == m
    assert type(m)(**d).encode() == data
    # repr is the constructor call.
    assert eval(repr(m), vars(tp)) == m  # noqa: S307 (our own repr)
    assert pickle.loads(pickle.dumps(m)) == m
    assert copy.deepcopy(m) == m


def test_every_kind_is_sampled():
    assert {m.KIND for m in samples()} == set(tp.MESSAGE_KINDS)
    assert [tp.MESSAGE_CLASSES[k].TAG for k in tp.MESSAGE_KINDS] == list(range(1, 10))


def test_equality_and_replace():
    a = DeviceTorque(1, T, [1.0], True)
    assert a == DeviceTorque(1, T, [1.0], True)
    assert a != DeviceTorque(1, T, [1.0], False)
    assert a != DeviceJointState(1, T, [1.0], [1.0])
    b = a.replace(seq=2, tau_nm=[2.0, 3.0])
    assert (b.seq, b.tau_nm, b.enabled) == (2, [2.0, 3.0], True)
    assert a.seq == 1
    with pytest.raises(TypeError, match="no field"):
        a.replace(torque=1)
    with pytest.raises(ValueError):
        a.replace(tau_nm=[0.0] * 9)
    with pytest.raises(AttributeError):
        a.seq = 5  # frozen


def test_names_match_the_rust_enums():
    assert tp.TELEOP_STATES == ("disabled", "aligning", "enabled", "hold", "fault")
    assert tp.FAULT_REASONS == (
        "tracking_error", "joint_limit", "velocity_limit", "non_finite", "stale_setpoint",
        "stale_slave_state", "link_lost", "peer_fault", "device_lost", "alignment_timeout",
        "session_refused",
    )
    assert tp.STATION_ROLES == ("master", "slave")
    assert tp.NULL_SPACE_LAWS == ("tmi", "yoshikawa", "none")
    assert tp.MESSAGE_KINDS[3] == "operator_command" and tp.JOINT_CAPACITY == 8


def test_enum_wire_indices_follow_the_name_order():
    # Heartbeat body: role, seq, sent_ns, state, fault: the state byte is the name's index.
    for i, state in enumerate(tp.TELEOP_STATES):
        assert Heartbeat("slave", 1, 1, state, None).encode() == bytes([2, 3, 1, 1, 1, i, 0])
    for i, reason in enumerate(tp.FAULT_REASONS):
        assert Heartbeat("master", 1, 1, "hold", reason).encode()[-2:] == bytes([1, i])
    for i, c in enumerate(tp.OPERATOR_COMMANDS[:-1]):
        assert Command(1, 1, 1, c).encode() == bytes([2, 4, 1, 1, 1, i])
    for i, law in enumerate(tp.NULL_SPACE_LAWS):
        assert Command(1, 1, 1, {"set_null_space_law": law}).encode()[-2:] == bytes([5, i])


# --- Constructor checks (what the Rust types check) -------------------------------------


@pytest.mark.parametrize(
    "build, error, match",
    [
        (lambda: DeviceJointState(1, 1, [0.0] * 9, []), ValueError, "exceeds capacity 8"),
        (lambda: DeviceTorque(1, 1, "1234", True), TypeError, "tau_nm"),
        (lambda: Setpoint(1, 1, [0.0], [0, 0], True, False, "enabled", 1), ValueError, "2 floats"),
        (lambda: Setpoint(1, 1, [0, 0], [0, 0], True, False, "on", 1), ValueError, "teleop state"),
        (lambda: Setpoint(-1, 1, [0, 0], [0, 0], True, False, "enabled", 1), OverflowError, None),
        (lambda: Setpoint(2**64, 1, [0, 0], [0, 0], True, False, "enabled", 1), OverflowError, None),
        (lambda: Setpoint(True, 1, [0, 0], [0, 0], True, False, "enabled", 1), TypeError, "bool"),
        (lambda: Setpoint(1.5, 1, [0, 0], [0, 0], True, False, "enabled", 1), TypeError, "seq"),
        (lambda: Setpoint(1, 1, [0, 0], [0, 0], 1, False, "enabled", 1), TypeError, "engaged"),
        (lambda: Heartbeat("operator", 1, 1, "hold", None), ValueError, "station role"),
        (lambda: Heartbeat("master", 1, 1, "hold", "oops"), ValueError, "fault reason"),
        (lambda: Command(1, 1, 1, "mode"), ValueError, "unknown operator command"),
        (lambda: Command(1, 1, 1, "set_null_space_law"), ValueError, "unknown operator command"),
        (lambda: Command(1, 1, 1, {"set_null_space_law": "rehab"}), ValueError, "null-space law"),
        (lambda: Command(1, 1, 1, {"law": "tmi"}), ValueError, "set_null_space_law"),
        (lambda: LinkHealth("master", 1, 1, 2**32, 0, 0, 0, 0, False, 0, 0, 0), OverflowError, None),
    ],
)
def test_constructor_refuses(build, error, match):
    with pytest.raises(error, match=match):
        build()


@pytest.mark.parametrize(
    "matrix, match",
    [
        ({"m00": 1.0, "m01": 2.0, "m11": 1.0}, "not positive definite"),
        ((0.0, 0.0, 1.0), "not positive definite"),
        ((math.nan, 0.0, 1.0), "not finite"),
        ({"m00": 1.0, "m01": 0.0}, "m00, m01, m11"),
        ({"m00": 1.0, "m01": 0.0, "m22": 1.0}, "no m11"),
        ((1.0, 0.0), "3 floats"),
    ],
)
def test_manipulability_must_be_spd(matrix, match):
    with pytest.raises(ValueError, match=match):
        SlaveState(1, 1, [], [], [0, 0], matrix, "enabled", 0, None, 1, 0)


def test_missing_and_unknown_fields_are_type_errors():
    with pytest.raises(TypeError):
        DeviceTorque(1, 1, [0.0])
    with pytest.raises(TypeError):
        DeviceTorque.from_dict({"seq": 1, "sent_ns": 1, "tau_nm": [], "enabled": True, "x": 1})


# --- Encode errors (the Rust encoder's checks) -------------------------------------------


@pytest.mark.parametrize(
    "m, reason, kind, field",
    [
        (Setpoint(1, 1, [math.nan, 0], [0, 0], True, False, "enabled", 1), "non_finite", "setpoint", "position_m"),
        (Setpoint(1, 1, [0, 0], [0, math.inf], True, False, "enabled", 1), "non_finite", "setpoint", "velocity_mps"),
        (SlaveState(1, 1, [0.0], [-math.inf], [0, 0], (1, 0, 1), "enabled", 0, None, 1, 0), "non_finite", "slave_state", "qd_radps"),
        (DeviceJointState(1, 1, [math.nan], [0.0]), "non_finite", "device_joint_state", "q_rad"),
        (DeviceTorque(1, 1, [0.0, math.nan], False), "non_finite", "device_torque", "tau_nm"),
        (JointCommand(1, 1, [0.0, 1.0], [0.0], True), "invalid_value", "joint_command", "qd_radps"),
        (LinkHealth("slave", 1, 1, 20, 10, 30, 0, 0, False, 0, 0, 0), "invalid_value", "link_health", "budget_effective_us"),
        (LinkHealth("slave", 1, 1, 10, 20, 15, 0, 0, False, 0, 0, 0), "invalid_value", "link_health", "budget_max_us"),
        (LinkHealth("slave", 1, 1, 10, 10, 10, 0, 0, False, 1, 2, 0), "invalid_value", "link_health", "hold_entries_without_link_fault"),
        (LinkTraffic("master", 1, 1, 0, 0, 5, 10, 9, 0, 0), "invalid_value", "link_traffic", "rtt_max_us"),
        (LinkTraffic("master", 1, 1, 0, 0, 0, 1, 1, 0, 0), "invalid_value", "link_traffic", "rtt_p50_us"),
    ],
    ids=lambda x: x if isinstance(x, str) else type(x).__name__,
)
def test_encode_refuses(m, reason, kind, field):
    with pytest.raises(EncodeError) as e:
        tp.encode(m)
    assert isinstance(e.value, ValueError)
    assert (e.value.reason, e.value.kind, e.value.field) == (reason, kind, field)
    if reason == "non_finite":
        assert str(e.value) == f"{kind} field `{field}` is not finite"
    else:
        assert str(e.value) == f"{kind} field `{field}` is out of range"
    with pytest.raises(EncodeError):
        m.encode()


def test_encode_of_another_object_is_a_type_error():
    with pytest.raises(TypeError, match="expected a message"):
        tp.encode({"seq": 1})


# --- Decode errors (the Rust decoder's checks) -------------------------------------------


def f64(x):
    return struct.pack("<d", x)


def device_state_bytes(q, qd):
    """A DeviceJointState body written by hand: seq=1, sent_ns=1, then two vectors."""
    out = bytes([2, 5, 1, 1, len(q)]) + b"".join(f64(v) for v in q)
    return out + bytes([len(qd)]) + b"".join(f64(v) for v in qd)


@pytest.mark.parametrize(
    "data, reason, kind, field, details, message",
    [
        (b"", "truncated", None, None, {"len": 0}, "message truncated (0 bytes)"),
        (b"\x02", "truncated", None, None, {"len": 1}, "message truncated (1 bytes)"),
        (b"\x63\x01", "unsupported_version", None, None, {"found": 99, "supported": 2}, None),
        (b"\x02\x00", "unknown_kind", None, None, {"tag": 0}, "unknown message kind tag 0"),
        (b"\x02\xc8", "unknown_kind", None, None, {"tag": 200}, None),
        # Heartbeat with the role 2 (only master 0 and slave 1 exist).
        (bytes([2, 3, 2, 1, 1, 0, 0]), "malformed", "heartbeat", None, {}, "malformed heartbeat body"),
        # A bool byte of 2 (DeviceTorque.enabled).
        (bytes([2, 6, 1, 1, 0, 2]), "malformed", "device_torque", None, {}, None),
        (device_state_bytes([0.0] * 9, []), "capacity_exceeded", "device_joint_state", "q_rad",
         {"len": 9, "capacity": 8}, "device_joint_state field `q_rad` has 9 entries, capacity is 8"),
        (device_state_bytes([0.0], [math.nan]), "non_finite", "device_joint_state", "qd_radps", {},
         "device_joint_state field `qd_radps` is not finite"),
        (device_state_bytes([], []) + b"\x00\x01", "trailing_bytes", "device_joint_state", None,
         {"extra": 2}, "2 trailing bytes after a device_joint_state message"),
        # LinkHealth with effective (4) < configured (5).
        (bytes([2, 7, 0, 1, 1, 5, 4, 9, 0, 0, 0, 0, 0, 0]), "invalid_value", "link_health",
         "budget_effective_us", {}, "link_health field `budget_effective_us` is out of range"),
        # JointCommand with 1 position and no rate.
        (bytes([2, 8, 1, 1, 1]) + f64(0.5) + bytes([0, 1]), "invalid_value", "joint_command", "qd_radps", {}, None),
    ],
)
def test_decode_refuses(data, reason, kind, field, details, message):
    with pytest.raises(DecodeError) as e:
        tp.decode(data)
    err = e.value
    assert isinstance(err, ValueError)
    assert (err.reason, err.kind, err.field, err.details) == (reason, kind, field, details)
    if message is not None:
        assert str(err) == message


def test_slave_state_matrix_not_spd_is_refused():
    good = SlaveState(1, 1, [], [], [0, 0], (1.0, 0.0, 1.0), "enabled", 0, None, 1, 1).encode()
    # Body: seq, sent_ns, len 0, len 0, ee (16 bytes), then m00, m01, m11.
    m01 = 2 + 4 + 16 + 8
    assert good[m01 : m01 + 8] == f64(0.0)
    bad = good[:m01] + f64(3.0) + good[m01 + 8 :]
    with pytest.raises(DecodeError) as e:
        tp.decode(bad)
    assert (e.value.reason, e.value.field) == ("not_spd", "manipulability")
    nan = good[:m01] + f64(math.nan) + good[m01 + 8 :]
    with pytest.raises(DecodeError) as e:
        tp.decode(nan)
    assert (e.value.reason, e.value.field) == ("non_finite", "manipulability")


def test_decode_as_another_kind():
    data = DeviceTorque(1, 1, [0.0], False).encode()
    with pytest.raises(DecodeError) as e:
        tp.decode_as("device_joint_state", data)
    assert e.value.reason == "unexpected_kind"
    assert e.value.details == {"expected": "device_joint_state", "found": "device_torque"}
    assert str(e.value) == "expected a device_joint_state message, got device_torque"
    with pytest.raises(DecodeError):
        tp.decode_as(DeviceJointState, data)
    with pytest.raises(ValueError, match="unknown message kind"):
        tp.decode_as("torque", data)
    with pytest.raises(TypeError, match="not a message class"):
        tp.decode_as(int, data)
    # A bad payload is reported as such, not as another kind.
    with pytest.raises(DecodeError) as e:
        tp.decode_as("device_torque", data[:-1])
    assert e.value.reason == "truncated"


def test_decode_input_types():
    with pytest.raises(TypeError):
        tp.decode(5)  # bytes(5) would be 5 zero bytes
    with pytest.raises(TypeError):
        tp.decode("0201")
    with pytest.raises(TypeError):
        tp.decode(None)


def test_random_bytes_never_crash():
    """Whatever the bytes, a message or a DecodeError (never a crash or another error)."""
    rng = random.Random(13)
    valid = [m.encode() for m in samples()]
    decoded = 0
    for i in range(20000):
        if i % 2:
            tag = rng.randrange(0, 11)
            body = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 80)))
            data = bytes([2 if i % 50 else rng.randrange(256), tag]) + body
        else:
            # A valid message with one to three bytes changed.
            data = bytearray(rng.choice(valid))
            for _ in range(rng.randrange(1, 4)):
                data[rng.randrange(len(data))] = rng.randrange(256)
            data = bytes(data)
        try:
            m = tp.decode(data)
        except DecodeError as e:
            assert e.reason in (
                "truncated", "unsupported_version", "unknown_kind", "malformed",
                "trailing_bytes", "capacity_exceeded", "non_finite", "not_spd", "invalid_value",
            )
            continue
        decoded += 1
        # What decodes is valid: it encodes, and its encoding decodes to it.
        assert tp.decode(tp.encode(m)) == m
    assert decoded > 0
