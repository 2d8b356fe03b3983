"""End to end: the bridge beside Zenoh peers that put real `protocol` messages, read by a
Python Zenoh subscriber (eclipse-zenoh 1.10.2) on the bridge's ROS key expressions, as a ROS
2 node on rmw_zenoh would: each sample's attachment, its CDR decoded by rosbags, the graph's
liveliness tokens.

- `test_bridge_beside_a_feeder`: the `feed_rig` example (known values for every field);
- `test_bridge_beside_real_stations`: the real `slave-station` and `master-station` (skipped
  when they are not built).
"""

import math
import os
import socket
import subprocess
import time

import pytest
import xxhash
import zenoh
from zenoh import ext

from conftest import target_release, to_plain

T0_NS = 1_767_225_600_000_000_000


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, timeout: float = 20.0) -> None:
    end = time.time() + timeout
    while time.time() < end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    pytest.fail(f"nothing listens on {port}")


class Recorder:
    """A Zenoh peer that dials the bridge and keeps every sample on `<domain>/**`."""

    def __init__(self, port: int, domain: int = 0):
        conf = zenoh.Config()
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("connect/endpoints", f'["tcp/127.0.0.1:{port}"]')
        conf.insert_json5("scouting/multicast/enabled", "false")
        self.session = zenoh.open(conf)
        self.samples = []
        self.sub = self.session.declare_subscriber(f"{domain}/**", self._on)
        self.domain = domain

    def _on(self, sample):
        att = sample.attachment
        self.samples.append(
            (
                str(sample.key_expr),
                sample.payload.to_bytes(),
                att.to_bytes() if att is not None else None,
                time.time_ns(),
            )
        )

    def tokens(self) -> list[str]:
        return [
            str(r.ok.key_expr)
            for r in self.session.liveliness().get(f"@ros2_lv/{self.domain}/**", timeout=5.0)
            if r.ok is not None
        ]

    def close(self):
        self.sub.undeclare()
        self.session.close()


def by_topic(tokens: list[str]) -> dict:
    """topic name -> (token, keyexpr) from the publishers' tokens (rmw_zenoh's layout)."""
    out = {}
    for tok in tokens:
        p = tok.split("/")
        if p[5] != "MP":
            continue
        topic = p[9].replace("%", "/")
        out[topic] = (tok, "/".join([p[1], topic.strip("/"), p[10], p[11]]))
    return out


def check_attachments(samples, token, start_ns, end_ns):
    """Every sample of one publisher: seq 1, 2, ... in order, its GID, a timestamp in the run."""
    gid = xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")
    seqs = []
    for _, _, att, _ in samples:
        assert att is not None and len(att) == 33
        seq, ts, g = ext.z_deserialize(
            tuple[ext.Int64, ext.Int64, list[ext.UInt8]], zenoh.ZBytes(att)
        )
        assert bytes(g) == gid
        assert start_ns <= ts <= end_ns
        seqs.append(seq)
    assert seqs == list(range(1, len(seqs) + 1))


def start(args, log):
    return subprocess.Popen([str(a) for a in args], stdout=log, stderr=subprocess.STDOUT, text=True)


def stop(proc, timeout=15):
    if proc.poll() is None:
        proc.terminate()
    return proc.wait(timeout=timeout)


def test_bridge_beside_a_feeder(bridge_bin, feed_bin, typestore, tmp_path):
    count = 40
    feed_port, bridge_port = free_port(), free_port()
    start_ns = time.time_ns()
    feed_log = open(tmp_path / "feed.log", "w")
    bridge_log = open(tmp_path / "bridge.log", "w")
    feed = start(
        [feed_bin, "--listen", f"tcp/127.0.0.1:{feed_port}", "--rig", "e2e",
         "--count", count, "--period-ms", 25, "--start-delay-ms", 5000],
        feed_log,
    )
    wait_port(feed_port)
    bridge = start(
        [bridge_bin, "--rig", "e2e", "--connect", f"tcp/127.0.0.1:{feed_port}",
         "--listen", f"tcp/127.0.0.1:{bridge_port}"],
        bridge_log,
    )
    wait_port(bridge_port)
    rec = Recorder(bridge_port)
    try:
        time.sleep(1.0)
        tokens = rec.tokens()
        assert feed.wait(timeout=60) == 0, (tmp_path / "feed.log").read_text()
        time.sleep(1.0)
    finally:
        rc = stop(bridge)
        rec.close()
    end_ns = time.time_ns()
    log = (tmp_path / "bridge.log").read_text()
    assert rc == 0, log

    # The graph: the node and its six publishers, all of this bridge's session.
    nodes = [t for t in tokens if t.split("/")[5] == "NN"]
    assert len(nodes) == 1 and nodes[0].endswith("/%/%/teleop_ros_bridge"), tokens
    pubs = by_topic(tokens)
    assert set(pubs) == {
        "/teleop/slave/joint_states", "/teleop/slave/ee_pose", "/teleop/slave/state",
        "/teleop/master/setpoint", "/teleop/master/state", "/teleop/master/device/joint_states",
    }

    got = {}
    for key, payload, att, t in rec.samples:
        got.setdefault(key, []).append((key, payload, att, t))
    assert set(got) == {ke for _, ke in pubs.values()}, sorted(got)
    for topic, (token, ke) in pubs.items():
        samples = got[ke]
        assert len(samples) == count, topic
        check_attachments(samples, token, start_ns, end_ns)
        ros_type = {"JointState_": "sensor_msgs/msg/JointState",
                    "PoseStamped_": "geometry_msgs/msg/PoseStamped",
                    "String_": "std_msgs/msg/String"}[ke.split("::")[-1].split("/")[0]]
        for n, (_, payload, _, _) in enumerate(samples, start=1):
            m = to_plain(typestore.deserialize_cdr(payload, ros_type))
            i = float(n)
            if ros_type != "std_msgs/msg/String":
                assert m["header"] == {
                    "stamp": {"sec": T0_NS // 10**9, "nanosec": n * 1_000_000},
                    "frame_id": "teleop_task",
                }
            if topic == "/teleop/slave/joint_states":
                assert m["name"] == ["theta1", "theta2"]
                assert m["position"] == [0.01 * i, -0.02 * i]
                assert m["velocity"] == [0.5, -0.25] and m["effort"] == []
            elif topic == "/teleop/master/device/joint_states":
                assert m["name"] == ["q1", "q2", "q3", "q4"]
                assert m["position"] == [0.1 * i, 0.2, 0.3, 0.4]
                assert m["velocity"] == [0.0, 0.0, 0.0, 1.0]
            elif topic == "/teleop/slave/ee_pose":
                assert m["pose"]["position"] == {"x": 0.3 + 0.001 * i, "y": -0.1, "z": 0.0}
                assert m["pose"]["orientation"] == {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
            elif topic == "/teleop/master/setpoint":
                assert m["pose"]["position"] == {"x": 0.3 + 0.001 * i, "y": 0.2 - 0.001 * i, "z": 0.0}
            elif topic == "/teleop/slave/state":
                assert m["data"] == ("hold" if n % 2 == 0 else "enabled")
            elif topic == "/teleop/master/state":
                assert m["data"] == "enabled"
    # The feeder's last payload does not decode: counted, nothing published for it.
    assert "refused SlaveState undecodable 1;" in log, log


def station(name: str):
    path = target_release() / name
    if not path.is_file():
        pytest.skip(f"{path} not built (cargo build --release --workspace --bins)")
    return path


def test_bridge_beside_real_stations(bridge_bin, typestore, tmp_path):
    slave_bin, master_bin = station("slave-station"), station("master-station")
    sp, mp, bp = free_port(), free_port(), free_port()
    logs = {n: open(tmp_path / f"{n}.log", "w") for n in ("slave", "master", "bridge")}
    slave = start([slave_bin, "--listen", f"tcp/127.0.0.1:{sp}", "--duration", 20], logs["slave"])
    wait_port(sp)
    master = start(
        [master_bin, "--connect", f"tcp/127.0.0.1:{sp}", "--listen", f"tcp/127.0.0.1:{mp}",
         "--duration", 12],
        logs["master"],
    )
    wait_port(mp)
    bridge = start(
        [bridge_bin, "--connect", f"tcp/127.0.0.1:{sp}", "--connect", f"tcp/127.0.0.1:{mp}",
         "--listen", f"tcp/127.0.0.1:{bp}", "--duration", 10],
        logs["bridge"],
    )
    wait_port(bp)
    rec = Recorder(bp)
    try:
        assert bridge.wait(timeout=40) == 0, (tmp_path / "bridge.log").read_text()
    finally:
        rec.close()
        for p in (master, slave):
            stop(p, timeout=30)
    pubs = {}
    for key, payload, att, _ in rec.samples:
        pubs.setdefault(key.split("/sensor_msgs")[0].split("/geometry_msgs")[0].split("/std_msgs")[0], []).append((payload, att))
    joints = pubs.get("0/teleop/slave/joint_states", [])
    poses = pubs.get("0/teleop/slave/ee_pose", [])
    assert len(joints) > 50 and len(joints) == len(poses), {k: len(v) for k, v in pubs.items()}
    assert len(pubs.get("0/teleop/master/setpoint", [])) > 50
    states = {"disabled", "aligning", "enabled", "hold", "fault"}
    for key in ("0/teleop/master/state", "0/teleop/slave/state"):
        texts = {typestore.deserialize_cdr(p, "std_msgs/msg/String").data for p, _ in pubs.get(key, [])}
        assert texts and all(t.split(":")[0] in states for t in texts), (key, texts)
    # Each joint state and end-effector pose come from one SlaveState: the slave's forward
    # kinematics (robots/slave_2dof.toml: x = 0.34 u(theta1) + 0.375 u(theta2 - 90 deg)) of
    # the one is the other.
    moved = 0.0
    first = None
    for (jp, _), (pp, _) in zip(joints, poses):
        j = typestore.deserialize_cdr(jp, "sensor_msgs/msg/JointState")
        p = typestore.deserialize_cdr(pp, "geometry_msgs/msg/PoseStamped")
        assert list(j.name) == ["theta1", "theta2"]
        assert (j.header.stamp.sec, j.header.stamp.nanosec) == (p.header.stamp.sec, p.header.stamp.nanosec)
        t1, t2 = j.position
        x = 0.34 * math.cos(t1) + 0.375 * math.cos(t2 - math.pi / 2)
        y = 0.34 * math.sin(t1) + 0.375 * math.sin(t2 - math.pi / 2)
        assert abs(x - p.pose.position.x) < 1e-6 and abs(y - p.pose.position.y) < 1e-6
        first = first or (x, y)
        moved = max(moved, math.hypot(x - first[0], y - first[1]))
    print(f"{len(joints)} slave states, the end-effector moved up to {moved:.3f} m")
