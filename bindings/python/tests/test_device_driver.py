"""End to end: the real master-station with `--device external`, driven by the example driver.

A slave-station and a master-station (from $TELEOP_BIN_DIR, default <repo>/target/release)
on loopback, and examples/device_driver.py as the master's device. The master must engage on
the Python device's joint states, send it enabled torques while ENABLED, and HOLD when the
device stops (`link_stale`). Timeouts are generous and only behaviour is checked (no latency
or rate bound), for a loaded 2-core host.
"""

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import bin_dir

pytest.importorskip("zenoh", reason="eclipse-zenoh is not installed (pip install eclipse-zenoh==1.10.2)")

import teleop_protocol as tp  # noqa: E402

DRIVER = Path(__file__).resolve().parents[1] / "examples" / "device_driver.py"
#: How long the driver runs, s; the master runs this long plus MASTER_EXTRA_S.
DRIVER_S = 8.0
MASTER_EXTRA_S = 12.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port: int, proc: subprocess.Popen, timeout_s: float) -> None:
    """Waits until something accepts on `port` (the station listens), or fails."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"station exited early with {proc.returncode}")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=1.0):
                return
        except OSError:
            time.sleep(0.1)
    raise AssertionError(f"nothing listens on port {port} after {timeout_s} s")


def stations():
    d = bin_dir()
    master, slave = d / "master-station", d / "slave-station"
    if not (master.is_file() and slave.is_file()):
        pytest.skip(
            f"no master-station/slave-station in {d} (build them with `cargo build --release "
            "--bins` at the repository root, or set TELEOP_BIN_DIR)"
        )
    return master, slave


def in_order(transitions, wanted):
    """Whether `wanted` (from, to, reason) steps appear in `transitions` in this order."""
    i = 0
    for t in transitions:
        if i < len(wanted) and (t["from"], t["to"], t["reason"]) == wanted[i]:
            i += 1
    return i == len(wanted)


def test_master_engages_on_the_python_device_and_holds_when_it_stops(tmp_path):
    master_bin, slave_bin = stations()
    rig = f"pytest-{os.getpid()}"
    slave_port, master_port = free_port(), free_port()
    logs = {n: open(tmp_path / f"{n}.log", "w") for n in ("slave", "master", "driver")}
    procs = []

    def diagnosis() -> str:
        for f in logs.values():
            if not f.closed:
                f.flush()
        return "\n".join(
            f"--- {n}.log\n{(tmp_path / f'{n}.log').read_text()[-3000:]}" for n in logs
        )

    try:
        slave = subprocess.Popen(
            [str(slave_bin), "--rig", rig, "--listen", f"tcp/127.0.0.1:{slave_port}",
             "--duration", "300", "--summary", str(tmp_path / "slave.json")],
            stdout=logs["slave"], stderr=subprocess.STDOUT,
        )
        procs.append(slave)
        wait_port(slave_port, slave, 60)
        master = subprocess.Popen(
            [str(master_bin), "--rig", rig, "--device", "external",
             "--connect", f"tcp/127.0.0.1:{slave_port}",
             "--listen", f"tcp/127.0.0.1:{master_port}",
             "--duration", str(DRIVER_S + MASTER_EXTRA_S),
             "--summary", str(tmp_path / "master.json")],
            stdout=logs["master"], stderr=subprocess.STDOUT,
        )
        procs.append(master)
        wait_port(master_port, master, 60)
        driver = subprocess.run(
            [sys.executable, str(DRIVER), "--rig", rig,
             "--connect", f"tcp/127.0.0.1:{master_port}",
             "--duration", str(DRIVER_S), "--wiggle-rad", "0.03",
             "--summary", str(tmp_path / "device.json")],
            stdout=logs["driver"], stderr=subprocess.STDOUT, timeout=120,
        )
        assert driver.returncode == 0, diagnosis()
        assert master.wait(timeout=120) == 0, diagnosis()
        slave.send_signal(signal.SIGINT)
        assert slave.wait(timeout=60) == 0, diagnosis()
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        for f in logs.values():
            f.close()

    diag = diagnosis()
    ms = json.loads((tmp_path / "master.json").read_text())
    dev = json.loads((tmp_path / "device.json").read_text())
    print(json.dumps(dev, indent=1))

    # The master ran on the external device and took every joint state it received.
    assert ms["rig"] == rig and ms["device"] == "external", diag
    assert ms["device_rejected"] == 0, diag
    # It engaged (it does not before the device has sent a joint state), followed, and held
    # when the device fell silent.
    steps = ms["state_transitions"]
    assert in_order(
        steps,
        [("disabled", "aligning", "operator_engage"), ("aligning", "enabled", "aligned")],
    ), f"{steps}\n{diag}"
    last_enabled = max(i for i, t in enumerate(steps) if t["to"] == "enabled")
    assert any(
        t["to"] == "hold" and t["reason"] == "link_stale" for t in steps[last_enabled:]
    ), f"{steps}\n{diag}"
    assert ms["final_state"] == "hold", diag

    # The driver's side: it published, and received the master's torques, enabled while
    # the master was ENABLED, 4 finite values each, none refused by the decoder.
    assert dev["states_sent"] > 100, diag
    assert dev["torques_rejected"] == 0 and dev["torques_wrong_length"] == 0, diag
    assert dev["torques_received"] > 0 and dev["torques_enabled"] > 0, diag
    last = tp.DeviceTorque.from_dict(dev["last_torque"])
    assert len(last.tau_nm) == 4 and all(math.isfinite(v) for v in last.tau_nm)
    assert dev["master_heartbeat_states"].get("enabled", 0) > 0, diag


def test_zenoh_payloads_decode_directly():
    """decode accepts a zenoh ZBytes as it comes in a sample's payload."""
    import zenoh

    m = tp.DeviceJointState(1, 2, [0.1, 0.2, 0.3, 0.4], [0.0] * 4)
    assert tp.decode(zenoh.ZBytes(m.encode())) == m
    assert tp.decode_as("device_joint_state", zenoh.ZBytes(m.encode())) == m


def test_driver_refuses_a_bad_rig():
    r = subprocess.run(
        [sys.executable, str(DRIVER), "--rig", "a/b", "--duration", "0"],
        capture_output=True, text=True, timeout=60,
    )
    assert r.returncode != 0
    assert "invalid rig name" in r.stderr
