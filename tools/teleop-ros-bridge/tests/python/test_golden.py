"""The bridge's bytes against independent implementations: rosbags (CDR and REP-2011 type
hashes), PyPI's xxhash (GIDs) and zenoh's own serializer (attachments); the key expressions and
liveliness tokens parsed by rmw_zenoh's rules (Jazzy, `liveliness_utils.cpp`, re-read here from
the format in design.md, not from the Rust code).
"""

import xxhash
import zenoh
from zenoh import ext

from conftest import to_plain

# rmw_zenoh docs/design.md (Jazzy, upstream 0.2.9), the `chatter` examples.
DESIGN_MD_STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"


def test_every_message_decodes_to_its_inputs(golden, typestore):
    assert len(golden["messages"]) == 6
    for m in golden["messages"]:
        raw = bytes.fromhex(m["cdr_hex"])
        assert raw[:4] == b"\x00\x01\x00\x00", m["topic"]  # CDR_LE encapsulation header
        msg = typestore.deserialize_cdr(raw, m["type"])
        assert to_plain(msg) == m["expect"], m["topic"]


def test_rosbags_encodes_the_same_bytes(golden, typestore):
    for m in golden["messages"]:
        raw = bytes.fromhex(m["cdr_hex"])
        msg = typestore.deserialize_cdr(raw, m["type"])
        assert bytes(typestore.serialize_cdr(msg, m["type"])) == raw, m["topic"]


def test_type_hashes_are_rep_2011_of_jazzy(golden, typestore):
    hashes = {t["type"]: t["hash"] for t in golden["type_hashes"]}
    assert set(hashes) == {
        "sensor_msgs/msg/JointState",
        "geometry_msgs/msg/PoseStamped",
        "std_msgs/msg/String",
    }
    for name, value in hashes.items():
        assert typestore.hash_rihs01(name) == value, name
    # rosbags' computation agrees with rmw_zenoh's own published value.
    assert typestore.hash_rihs01("std_msgs/msg/String") == DESIGN_MD_STRING_HASH


def dds_name(ros_name: str) -> str:
    pkg, kind, name = ros_name.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def parse_qos(text: str) -> dict:
    """rmw_zenoh's keyexpr_to_qos: 6 ':' parts; history 2, deadline 2, lifespan 2, liveliness
    3 ',' parts; empty means rmw_zenoh's default (reliable, volatile, keep-last 42)."""
    parts = text.split(":")
    assert len(parts) == 6, text
    hist, deadline, lifespan, live = (p.split(",") for p in parts[2:])
    assert (len(hist), len(deadline), len(lifespan), len(live)) == (2, 2, 2, 3), text
    return {
        "reliability": int(parts[0]) if parts[0] else 1,
        "durability": int(parts[1]) if parts[1] else 2,
        "history": int(hist[0]) if hist[0] else 1,
        "depth": int(hist[1]) if hist[1] else 42,
        "rest_default": all(v == "" for v in deadline + lifespan + live),
    }


def test_tokens_and_keyexprs_follow_rmw_zenoh(golden):
    node, *pubs = golden["entities"]
    n = node["token"].split("/")
    assert n[0] == "@ros2_lv" and n[5] == "NN" and len(n) == 9, node["token"]
    assert n[3] == n[4], "a node's entity id is its node id"
    assert n[6:9] == ["%", "%", "teleop_ros_bridge"]
    ids = set()
    for p in pubs:
        t = p["token"].split("/")
        assert len(t) == 13 and all(t), p["token"]
        assert t[0] == "@ros2_lv" and t[5] == "MP"
        assert t[1:4] == n[1:4], "same domain, session and node as the node"
        assert t[6:9] == n[6:9]
        ids.add(t[4])
        assert t[9].replace("%", "/") == p["topic"]
        assert t[10] == dds_name(p["type"])
        assert t[11] == p["type_hash"]
        assert parse_qos(t[12]) == {
            "reliability": 1,
            "durability": 2,
            "history": 1,
            "depth": 10,
            "rest_default": True,
        }
        assert p["keyexpr"] == "/".join(
            [t[1], p["topic"].strip("/"), dds_name(p["type"]), p["type_hash"]]
        )
    assert len(ids) == len(pubs) and n[4] not in ids


def test_gids_are_xxh3_128_of_the_tokens(golden):
    for e in golden["entities"]:
        h = xxhash.xxh3_128_intdigest(e["token"].encode())
        # low 64 bits first, then high, each little endian == the u128 little endian
        assert bytes.fromhex(e["gid_hex"]) == h.to_bytes(16, "little"), e["token"]


def test_attachment_is_zenoh_ext_serialization(golden):
    a = golden["attachment"]
    raw = bytes.fromhex(a["bytes_hex"])
    assert len(raw) == 33
    want = ext.z_serialize(
        (ext.Int64(a["sequence_number"]), ext.Int64(a["source_timestamp_ns"]), bytes.fromhex(a["gid_hex"]))
    )
    assert want.to_bytes() == raw
    seq, ts, gid = ext.z_deserialize(
        tuple[ext.Int64, ext.Int64, list[ext.UInt8]], zenoh.ZBytes(raw)
    )
    assert (seq, ts, bytes(gid)) == (
        a["sequence_number"],
        a["source_timestamp_ns"],
        bytes.fromhex(a["gid_hex"]),
    )
