#!/usr/bin/env python3
"""An example external device driver for a master station, in Python.

The master station run with ``--device external`` reads its device's joints from
``teleop/<rig>/master/device/joint_state`` (``DeviceJointState``: every joint's position and
rate) and publishes the torques to apply on ``teleop/<rig>/master/device/torque``
(``DeviceTorque``, every control cycle; ``enabled`` is true only while the master is ALIGNING
or ENABLED, and false means: apply nothing). It does not engage before the device has sent a
joint state, and a device silent for its HOLD budget (20 ms by default) makes it HOLD.

This driver stands in for the hardware with a small simulation of a 4-joint planar device
(the master of the paper, 4 revolute joints) held by an operator:

* each joint ``i`` is a rotor of inertia ``J`` (kg m^2) with viscous friction ``b``
  (N m s/rad), independent of the others (no arm dynamics);
* the operator's hand is a joint-space spring and damper (``k_hand`` N m/rad, ``d_hand``
  N m s/rad) pulling the joints towards a reference pose: ``q0`` (by default the paper's
  start pose of the master, where the slave starts too) plus, if asked, a sine of amplitude
  ``--wiggle-rad`` on joint 0 (the operator moving the device);
* the motor applies the master's newest torque, clamped to ``--tau-max``, only while that
  torque says ``enabled`` and is younger than ``--torque-timeout-ms`` (otherwise none: the
  device "brakes" to what the hand does);
* ``J q'' = tau_motor + k_hand (q_ref - q) - d_hand q' - b q'``, integrated by semi-implicit
  Euler in substeps of at most 1 ms, with the joints kept within +-pi.

Every ``1 / --rate-hz`` s it publishes the joints as a ``DeviceJointState`` (``seq`` from 1,
``sent_ns`` the UNIX time in ns). Every payload is encoded and decoded by
``teleop_protocol`` (the Rust ``protocol`` crate), never by hand.

Example, beside a slave and a master on one machine::

    slave-station --listen tcp/127.0.0.1:7447 &
    master-station --device external --connect tcp/127.0.0.1:7447 \\
        --listen tcp/127.0.0.1:7448 --duration 30 --summary master.json &
    python examples/device_driver.py --connect tcp/127.0.0.1:7448 --duration 20 \\
        --wiggle-rad 0.05 --summary device.json

``--summary`` writes what the driver saw (states sent, torques received and enabled, the
master's heartbeat states) as JSON on exit.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from dataclasses import dataclass, field

import zenoh

import teleop_protocol as tp
from teleop_protocol import keys

#: The paper's start pose of the 4-joint master, rad (``control::paper::MASTER_Q0``).
MASTER_Q0 = (-0.63, 0.25, 0.28, 0.09)


@dataclass
class TorqueInbox:
    """The newest torque from the master and counts of what arrived (thread-safe)."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    newest: tp.DeviceTorque | None = None
    newest_at: float = 0.0
    received: int = 0
    enabled: int = 0
    rejected: int = 0
    wrong_length: int = 0
    last_error: str | None = None
    master_states: dict[str, int] = field(default_factory=dict)

    def on_torque(self, sample: zenoh.Sample, key: str, joints: int) -> None:
        """Zenoh callback of the torque subscription."""
        if not keys.is_subscribed_key(key, str(sample.key_expr)):
            return
        now = time.monotonic()
        try:
            torque = tp.decode_as(tp.DeviceTorque, sample.payload.to_bytes())
        except tp.DecodeError as e:
            with self.lock:
                self.rejected += 1
                self.last_error = f"{e.reason}: {e}"
            return
        with self.lock:
            self.received += 1
            if len(torque.tau_nm) != joints:
                self.wrong_length += 1
                return
            self.enabled += int(torque.enabled)
            self.newest, self.newest_at = torque, now

    def on_heartbeat(self, sample: zenoh.Sample, key: str) -> None:
        """Zenoh callback of the master's heartbeat: counts the master's states."""
        if not keys.is_subscribed_key(key, str(sample.key_expr)):
            return
        try:
            hb = tp.decode_as(tp.Heartbeat, sample.payload.to_bytes())
        except tp.DecodeError:
            return
        with self.lock:
            self.master_states[hb.state] = self.master_states.get(hb.state, 0) + 1

    def motor_torque(self, now: float, timeout_s: float) -> list[float] | None:
        """The torque to apply now: the newest one if enabled and fresh, else None."""
        with self.lock:
            t = self.newest
            if t is None or not t.enabled or now - self.newest_at > timeout_s:
                return None
            return t.tau_nm


@dataclass
class Device:
    """The simulated device: independent rotors held by the operator's hand (see above)."""

    q: list[float]
    inertia: float = 0.02
    friction: float = 0.05
    k_hand: float = 2.0
    d_hand: float = 0.3
    tau_max: float = 2.0
    qd: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.qd = [0.0] * len(self.q)

    def step(self, dt: float, q_ref: list[float], tau: list[float] | None) -> None:
        """Advances the joints by ``dt`` s under the hand and the motor torque ``tau``."""
        n = max(1, math.ceil(dt / 1e-3))
        h = dt / n
        for _ in range(n):
            for i in range(len(self.q)):
                motor = 0.0 if tau is None else max(-self.tau_max, min(self.tau_max, tau[i]))
                hand = self.k_hand * (q_ref[i] - self.q[i]) - self.d_hand * self.qd[i]
                acc = (motor + hand - self.friction * self.qd[i]) / self.inertia
                self.qd[i] += h * acc
                self.q[i] += h * self.qd[i]
                if abs(self.q[i]) > math.pi:
                    self.q[i] = math.copysign(math.pi, self.q[i])
                    self.qd[i] = 0.0


def zenoh_config(args: argparse.Namespace) -> zenoh.Config:
    """A peer configuration on the given endpoints, multicast scouting off (as the stations)."""
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(args.mode))
    if args.connect:
        conf.insert_json5("connect/endpoints", json.dumps(args.connect))
    if args.listen:
        conf.insert_json5("listen/endpoints", json.dumps(args.listen))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if args.transport == "low-latency":
        # The stations' transport (`master-station --help`, --transport), used only when both
        # ends of a link ask for it. On a loaded host a default-transport session beside the
        # stations was seen to receive a small part of the master's 1 kHz torques.
        conf.insert_json5("transport/unicast/lowlatency", "true")
        conf.insert_json5("transport/unicast/qos/enabled", "false")
    return conf


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--rig", default=keys.DEFAULT_RIG, help="rig name (default: %(default)s)")
    p.add_argument("-e", "--connect", action="append", default=[], help="endpoint to connect to, e.g. tcp/127.0.0.1:7448 (repeatable)")
    p.add_argument("-l", "--listen", action="append", default=[], help="endpoint to listen on (repeatable)")
    p.add_argument("--mode", choices=["peer", "client"], default="peer", help="zenoh mode (default: %(default)s)")
    p.add_argument("--transport", choices=["low-latency", "default"], default="low-latency", help="zenoh unicast transport: the stations' LowLatency one (the default) or zenoh's default")
    p.add_argument("--rate-hz", type=float, default=500.0, help="joint states per second (default: %(default)s)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--q0", type=float, nargs=4, default=list(MASTER_Q0), metavar="RAD", help="the hand's reference pose, rad (default: the paper's master start pose)")
    p.add_argument("--wiggle-rad", type=float, default=0.0, help="amplitude of the hand's sine on joint 0, rad (default: 0, still)")
    p.add_argument("--wiggle-period-s", type=float, default=4.0, help="period of that sine, s (default: %(default)s)")
    p.add_argument("--tau-max", type=float, default=2.0, help="motor torque limit per joint, N m (default: %(default)s)")
    p.add_argument("--torque-timeout-ms", type=float, default=50.0, help="apply no torque older than this, ms (default: %(default)s)")
    p.add_argument("--summary", default=None, metavar="FILE.json", help="write what the driver saw here on exit")
    args = p.parse_args(argv)
    keys.validate_rig(args.rig)
    if not args.rate_hz > 0:
        p.error("--rate-hz must be positive")
    return args


def run(args: argparse.Namespace) -> dict:
    """Runs the driver until its duration ends or a signal arrives; returns its summary."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    joints = len(args.q0)
    inbox = TorqueInbox()
    device = Device(q=list(args.q0), tau_max=args.tau_max)
    state_key = keys.device_joint_state(args.rig)
    torque_key = keys.device_torque(args.rig)
    heartbeat_key = keys.master_heartbeat(args.rig)
    zenoh.init_log_from_env_or("error")
    sent = 0
    late = 0
    started = time.monotonic()
    with zenoh.open(zenoh_config(args)) as session:
        publisher = session.declare_publisher(
            state_key,
            priority=zenoh.Priority.REAL_TIME,
            congestion_control=zenoh.CongestionControl.DROP,
            express=True,
        )
        # Subscribed as the stations do (keys.subscription: the first chunk a wildcard),
        # keeping only samples on the key itself.
        session.declare_subscriber(
            keys.subscription(torque_key), lambda s: inbox.on_torque(s, torque_key, joints)
        )
        session.declare_subscriber(
            keys.subscription(heartbeat_key), lambda s: inbox.on_heartbeat(s, heartbeat_key)
        )
        period = 1.0 / args.rate_hz
        timeout_s = args.torque_timeout_ms * 1e-3
        omega = 2.0 * math.pi / args.wiggle_period_s
        t_prev = time.monotonic()
        next_tick = t_prev
        while not stop.is_set():
            now = time.monotonic()
            if args.duration is not None and now - started >= args.duration:
                break
            # A stall of this process is not integrated as one huge step.
            dt = min(now - t_prev, 0.02)
            t_prev = now
            q_ref = list(args.q0)
            q_ref[0] += args.wiggle_rad * math.sin(omega * (now - started))
            device.step(dt, q_ref, inbox.motor_torque(now, timeout_s))
            sent += 1
            state = tp.DeviceJointState(sent, time.time_ns(), device.q, device.qd)
            publisher.put(state.encode())
            next_tick += period
            delay = next_tick - time.monotonic()
            if delay > 0:
                stop.wait(delay)
            else:
                late += 1
                if delay < -10 * period:
                    next_tick = time.monotonic()  # far behind: restart the schedule
    with inbox.lock:
        return {
            "rig": args.rig,
            "duration_s": time.monotonic() - started,
            "states_sent": sent,
            "late_ticks": late,
            "torques_received": inbox.received,
            "torques_enabled": inbox.enabled,
            "torques_rejected": inbox.rejected,
            "torques_wrong_length": inbox.wrong_length,
            "last_error": inbox.last_error,
            "last_torque": None if inbox.newest is None else inbox.newest.to_dict(),
            "master_heartbeat_states": inbox.master_states,
            "final_q_rad": device.q,
        }


def main(argv: list[str] | None = None) -> int:
    """Entry point: runs the driver, prints (and writes) its summary."""
    args = parse_args(argv)
    summary = run(args)
    text = json.dumps(summary, indent=2)
    if args.summary:
        with open(args.summary, "w", encoding="utf-8") as f:
            f.write(text + "\n")
    print(
        f"device driver: {summary['states_sent']} joint states sent, "
        f"{summary['torques_received']} torques received ({summary['torques_enabled']} enabled, "
        f"{summary['torques_rejected']} rejected) in {summary['duration_s']:.1f} s",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
