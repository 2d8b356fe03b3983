//! Writes the seed corpora of the fuzz targets: `seeds DIR` fills `DIR/<target>/seed-*`.
//!
//! Seeds are valid inputs the fuzzer mutates from: one encoding of every sample message of
//! `protocol/tests/common` (each kind, in each kind's `decode_as` corpus too), setpoint
//! streams for the gate and scripts for the receive path that engage the slave (under one
//! master session, the master alive) and then disturb it (replays, other sessions, the
//! master lost and back), and the shipped TOML files (the station examples, the relay's
//! presets). Re-running rewrites the same files.

use std::path::Path;

use protocol::{Message, MessageKind, OperatorCommand, Setpoint, TeleopState, encode_to_vec};

#[path = "../../../protocol/tests/common/mod.rs"]
#[allow(dead_code)]
mod common;

const MASTER_EXAMPLE: &str = include_str!("../../../master-station/master.example.toml");
const SLAVE_EXAMPLE: &str = include_str!("../../../slave-station/slave.example.toml");

/// Where the simulated slave starts (`teleop::pair::SLAVE_START_M`, reachable).
const SLAVE_START_M: [f64; 2] = [0.48, -0.35];

fn write(dir: &Path, target: &str, name: &str, bytes: &[u8]) -> std::io::Result<()> {
    let d = dir.join(target);
    std::fs::create_dir_all(&d)?;
    std::fs::write(d.join(format!("seed-{name}")), bytes)
}

fn encoded(m: &Message) -> Vec<u8> {
    encode_to_vec(m).expect("the samples are valid")
}

/// The `decode_as` target of a kind.
fn target_of(kind: MessageKind) -> String {
    format!("decode_as_{}", kind.as_str())
}

/// `slave_gate` frames: [u16 step in us][u8 len][payload].
fn gate_frame(out: &mut Vec<u8>, step_us: u16, payload: &[u8]) {
    assert!(step_us < gate_step::PEER_BLIP, "a time step");
    out.extend_from_slice(&step_us.to_le_bytes());
    out.push(payload.len() as u8);
    out.extend_from_slice(payload);
}

/// `slave_gate` steps that are events (fuzz/src/slave.rs, `gate_step`).
mod gate_step {
    pub const PEER_GONE: u16 = 0xfffd;
    pub const PEER_BACK: u16 = 0xfffc;
    pub const PEER_BLIP: u16 = 0xfffb;
}

/// A `slave_gate` frame whose step is the master's liveliness event `step`.
fn gate_event(out: &mut Vec<u8>, step: u16, payload: &[u8]) {
    out.extend_from_slice(&step.to_le_bytes());
    out.push(payload.len() as u8);
    out.extend_from_slice(payload);
}

/// `slave_receive` op 1: a stream of setpoints (see fuzz/src/slave.rs).
#[allow(clippy::too_many_arguments)]
fn stream(out: &mut Vec<u8>, flags: u8, d: [i16; 2], v: [i16; 2], sent_off: i16, repeat: u8) {
    out.push(1);
    out.push(flags);
    for x in [d[0], d[1], v[0], v[1], sent_off] {
        out.extend_from_slice(&x.to_le_bytes());
    }
    out.push(repeat);
}

/// `slave_receive` op 7: an extreme setpoint; `who` 0 the master's session, 1 the second
/// master's, 2 the master's previous one, 3 `raw` (see fuzz/src/slave.rs).
#[allow(clippy::too_many_arguments)]
fn extreme(
    out: &mut Vec<u8>,
    seq: u64,
    sent_ns: u64,
    f: [f64; 4],
    bools: [u8; 2],
    state: u8,
    who: u8,
    raw: u64,
) {
    out.push(7);
    out.extend(seq.to_le_bytes());
    out.extend(sent_ns.to_le_bytes());
    for v in f {
        out.extend(v.to_le_bytes());
    }
    out.extend(bools);
    out.push(state);
    out.push(who);
    if who % 4 == 3 {
        out.extend(raw.to_le_bytes());
    }
}

/// `slave_receive` flags of op 1: master state ENABLED (bits 4..), and `extra` (bit 0
/// disengaged, 1 clutch, 2 the second master's session, 3 the same seq).
const fn flags(extra: u8) -> u8 {
    (2 << 4) | extra
}

fn main() -> std::io::Result<()> {
    let dir = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "fuzz/corpus".into());
    let dir = Path::new(&dir);
    let samples = common::samples();

    // decode, decode_as_<kind>: every sample; each kind's corpus also gets one message of
    // another kind (the UnexpectedKind path).
    for (name, m) in &samples {
        let bytes = encoded(m);
        write(dir, "decode", name, &bytes)?;
        write(dir, &target_of(m.kind()), name, &bytes)?;
    }
    let engage = encoded(&common::cmd(OperatorCommand::Engage));
    for kind in MessageKind::ALL {
        if *kind != MessageKind::OperatorCommand {
            write(dir, &target_of(*kind), "other-kind", &engage)?;
        }
    }

    // encode: [buffer size][kind][fields...]; all-zero fields are a valid message of each
    // kind, 0xff bytes make NaNs.
    for kind in MessageKind::ALL {
        let mut zeros = vec![255u8, kind.tag() - 1];
        zeros.extend([0u8; 160]);
        write(dir, "encode", &format!("{}-zeros", kind.as_str()), &zeros)?;
        let mut ones = vec![16u8, kind.tag() - 1];
        ones.extend([0xffu8; 160]);
        write(dir, "encode", &format!("{}-ones", kind.as_str()), &ones)?;
    }

    // slave_gate: 200 ms of a 1 kHz setpoint stream of one master session, sent 1 ms before
    // it arrives; then a stale one, and one from the future.
    let t0: u64 = 1_700_000_000_000_000_000;
    let session_a: u64 = 0x5e55_a001;
    let at = |session: u64, seq: u64, sent_ns: u64| Setpoint {
        seq,
        sent_ns,
        position_m: [0.48, -0.35],
        velocity_mps: [0.0, 0.0],
        engaged: true,
        clutch: false,
        master_state: TeleopState::Enabled,
        session,
    };
    let sp = |k: u64, sent_ns: u64| at(session_a, k + 1, sent_ns);
    let mut gate = Vec::new();
    for k in 0..200u64 {
        let b = encoded(&sp(k, t0 + k * 1_000_000).into());
        gate_frame(&mut gate, 1000, &b);
    }
    gate_frame(&mut gate, 1000, &encoded(&sp(200, t0).into()));
    gate_frame(
        &mut gate,
        1000,
        &encoded(&sp(201, t0 + 10_000_000_000).into()),
    );
    write(dir, "slave_gate", "stream", &gate)?;

    // slave_gate, sessions: session A bound; the same bytes again, re-stamped, an older seq,
    // a seq jump, a second master (B) and session 0; the master's token goes (A ends: its
    // traffic is ended_session, B's is no_live_peer) and comes back (C binds); C falls silent
    // for 2.1 s and D takes over (C ends); a loss and return between two payloads ends D (E
    // binds).
    let (b_s, c_s, d_s, e_s) = (0x5e55_b002, 0x5e55_c003, 0x5e55_d004, 0x5e55_e005);
    let mut g = Vec::new();
    let mut now = t0;
    let frame = |g: &mut Vec<u8>, now: &mut u64, step_us: u16, session: u64, seq: u64| {
        *now += u64::from(step_us) * 1_000;
        gate_frame(
            g,
            step_us,
            &encoded(&at(session, seq, *now - 1_000_000).into()),
        );
    };
    for k in 1..=50 {
        frame(&mut g, &mut now, 1000, session_a, k);
    }
    let last = encoded(&at(session_a, 50, now - 1_000_000).into());
    gate_frame(&mut g, 0, &last); // the same bytes: replayed
    frame(&mut g, &mut now, 1000, session_a, 50); // re-stamped: replayed
    frame(&mut g, &mut now, 1000, session_a, 20); // older: replayed
    frame(&mut g, &mut now, 1000, session_a, 51 + 2_000_000); // seq_jump
    frame(&mut g, &mut now, 1000, b_s, 1); // foreign_session
    frame(&mut g, &mut now, 1000, 0, 52); // foreign_session (0)
    frame(&mut g, &mut now, 1000, session_a, 52);
    gate_event(
        &mut g,
        gate_step::PEER_GONE,
        &encoded(&at(session_a, 53, now - 1_000_000).into()),
    );
    frame(&mut g, &mut now, 1000, session_a, 54); // ended_session
    frame(&mut g, &mut now, 1000, b_s, 2); // no_live_peer
    gate_event(
        &mut g,
        gate_step::PEER_BACK,
        &encoded(&at(session_a, 55, now - 1_000_000).into()),
    );
    for k in 1..=50 {
        frame(&mut g, &mut now, 1000, c_s, k);
    }
    for _ in 0..33 {
        now += 65_000_000;
        gate_frame(&mut g, 65_000, &[]);
    }
    frame(&mut g, &mut now, 1000, d_s, 1); // takes over from C
    frame(&mut g, &mut now, 1000, c_s, 51); // ended_session
    for k in 2..=20 {
        frame(&mut g, &mut now, 1000, d_s, k);
    }
    gate_event(
        &mut g,
        gate_step::PEER_BLIP,
        &encoded(&at(d_s, 21, now - 1_000_000).into()),
    );
    for k in 1..=20 {
        frame(&mut g, &mut now, 1000, e_s, k);
    }
    write(dir, "slave_gate", "sessions", &g)?;

    // slave_receive: engage (about 1 s at the start pose, the master alive: its session
    // binds), follow a slow motion, then a gap, a replay, a bit flip, a truncation, a NaN
    // setpoint and a far one.
    let en = flags(0);
    let mut script = Vec::new();
    stream(&mut script, en, [0, 0], [0, 0], -10, 255);
    stream(&mut script, en, [0, 0], [20, 0], -10, 100);
    script.extend([5, 10]); // 40 ms of silence: HOLD
    stream(&mut script, en, [80, 0], [0, 0], -10, 255);
    script.extend([2, 3, 0x05, 0x00, 0x03, 4, 12, 6, 0]);
    extreme(
        &mut script,
        7,
        t0,
        [f64::NAN, 0.0, 1e300, 0.0],
        [1, 0],
        2,
        0,
        0,
    );
    stream(&mut script, en, [2000, -1000], [0, 0], -10, 10);
    write(dir, "slave_receive", "engage-then-disturb", &script)?;
    let mut fast = Vec::new();
    stream(&mut fast, en, [0, 0], [0, 0], -10, 255);
    stream(&mut fast, en, [0, 0], [30000, -30000], -10, 50);
    write(dir, "slave_receive", "engaged-fast-velocity", &fast)?;
    let mut old = Vec::new();
    stream(&mut old, en, [0, 0], [0, 0], -10, 255);
    stream(&mut old, en, [10, 0], [0, 0], -30000, 20);
    stream(&mut old, flags(8), [10, 0], [0, 0], -10, 5);
    stream(&mut old, en, [0, 0], [0, 0], 30000, 20);
    write(dir, "slave_receive", "old-and-future-stamps", &old)?;
    // Engaged, then replays (the same bytes, the same seq re-stamped, a forged far seq) and
    // a second master: foreign while the master sends, taking over after 2 s of its silence
    // (the master's own setpoints are then ended_session).
    let mut replays = Vec::new();
    stream(&mut replays, en, [0, 0], [0, 0], -10, 255);
    stream(&mut replays, en, [0, 0], [10, 0], -10, 50);
    replays.extend([2, 2, 2]);
    stream(&mut replays, flags(8), [0, 0], [0, 0], -10, 5);
    let reachable = [SLAVE_START_M[0], SLAVE_START_M[1], 0.0, 0.0];
    extreme(&mut replays, u64::MAX, 0, reachable, [1, 0], 2, 0, 0);
    extreme(&mut replays, 1, 0, reachable, [1, 0], 2, 3, 0);
    stream(&mut replays, flags(4), [0, 0], [0, 0], -10, 10);
    stream(&mut replays, en, [0, 0], [0, 0], -10, 50);
    replays.extend([5, 255, 5, 255, 5, 10]); // 2.08 s of silence
    stream(&mut replays, flags(4), [0, 0], [0, 0], -10, 100);
    stream(&mut replays, en, [0, 0], [0, 0], -10, 20);
    write(
        dir,
        "slave_receive",
        "replays-and-a-second-master",
        &replays,
    )?;
    // Engaged, then the master's token goes (its session ends), its traffic and a replay
    // while gone, a second master's setpoint (no live master), the master back as a new
    // session, a fault reset, engage again, and the previous session's traffic.
    let mut lost = Vec::new();
    stream(&mut lost, en, [0, 0], [0, 0], -10, 255);
    lost.extend([6, 1]);
    stream(&mut lost, en, [0, 0], [0, 0], -10, 10);
    lost.push(2);
    stream(&mut lost, flags(4), [0, 0], [0, 0], -10, 2);
    lost.extend([5, 50, 6, 1, 6, 2]);
    stream(&mut lost, en, [0, 0], [0, 0], -10, 255);
    stream(&mut lost, en, [0, 0], [0, 0], -10, 255);
    extreme(&mut lost, 1 << 40, 0, reachable, [1, 0], 2, 2, 0);
    stream(&mut lost, en, [0, 0], [0, 0], -10, 20);
    write(dir, "slave_receive", "master-lost-and-back", &lost)?;

    // Station configs: the shipped examples and a few variants.
    write(dir, "config_master", "example", MASTER_EXAMPLE.as_bytes())?;
    write(
        dir,
        "config_master",
        "rehab",
        b"mode = \"rehab\"\nrate_hz = 500\n[registration]\nmotion_scale = 0.5\n",
    )?;
    write(
        dir,
        "config_master",
        "external",
        b"device = \"external\"\nauto_engage = false\n[link_rule]\nadaptive = false\n",
    )?;
    write(dir, "config_master", "empty", b"")?;
    write(dir, "config_slave", "example", SLAVE_EXAMPLE.as_bytes())?;
    write(dir, "config_slave", "external", b"robot = \"external\"\nrate_hz = 4000\nwatchdog_budget_ms = 5.0\n[playout]\nmax_ms = 0.0\n")?;
    write(dir, "config_slave", "empty", b"")?;

    // Relay profiles: the presets, the module's documented example, and settings after it.
    for (name, text) in teleop_relay::profile::PRESETS {
        write(dir, "relay_profile", name, text.as_bytes())?;
    }
    let doc = "description = \"doc example\"\nseed = 1\n[link]\ndelay_ms = 25.0\njitter_ms = 8.0\n\
        jitter_distribution = \"normal\"\njitter_correlation = 0.5\nloss = 0.005\n\
        [link.gilbert_elliott]\np = 0.001\nr = 0.3\nbad_loss = 1.0\n[link.rate]\nmbit_s = 20.0\n\
        burst_kb = 16.0\nqueue_kb = 256.0\n[up]\ndelay_ms = 30.0\n[[outage]]\nat_s = 20.0\n\
        for_s = 2.0\ndirection = \"both\"\nkind = \"partition\"\n[[change]]\nat_s = 30.0\n\
        ramp_s = 10.0\nlink = { delay_ms = 150.0 }\n";
    write(dir, "relay_profile", "doc-example", doc.as_bytes())?;
    let set = format!(
        "{doc}\n#SET\ndelay_ms=150 rate.mbit_s=5 gilbert_elliott=off jitter_distribution=pareto\n"
    );
    write(dir, "relay_profile", "doc-example-set", set.as_bytes())?;

    // Relay control channel.
    write(
        dir,
        "relay_control",
        "session",
        b"show\nset up delay_ms=150 loss=0.01\ncut both partition\nheal\nset rate.mbit_s=5 rate.queue_kb=64\n\
          set down gilbert_elliott.p=0.01\npreset wifi\ncut up reset\nstats\nhelp\n",
    )?;
    Ok(())
}
