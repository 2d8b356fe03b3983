//! Writes the seed corpora of the fuzz targets: `seeds DIR` fills `DIR/<target>/seed-*`.
//!
//! Seeds are valid inputs the fuzzer mutates from: one encoding of every sample message of
//! `protocol/tests/common` (each kind, in each kind's `decode_as` corpus too), scripts for
//! the receive path that engage the slave and then disturb it, and the shipped TOML files
//! (the station examples, the relay's presets). Re-running rewrites the same files.

use std::path::Path;

use protocol::{Message, MessageKind, Setpoint, TeleopState, encode_to_vec};

#[path = "../../../protocol/tests/common/mod.rs"]
#[allow(dead_code)]
mod common;

const MASTER_EXAMPLE: &str = include_str!("../../../master-station/master.example.toml");
const SLAVE_EXAMPLE: &str = include_str!("../../../slave-station/slave.example.toml");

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
    out.extend_from_slice(&step_us.to_le_bytes());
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
    let engage = encoded(&Message::from(protocol::OperatorCommand::Engage));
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

    // slave_gate: one second of a 1 kHz setpoint stream, sent 1 ms before it arrives;
    // then a stale one, and one from the future.
    let t0: u64 = 1_700_000_000_000_000_000;
    let sp = |k: u64, sent_ns: u64| Setpoint {
        seq: k + 1,
        sent_ns,
        position_m: [0.48, -0.35],
        velocity_mps: [0.0, 0.0],
        engaged: true,
        clutch: false,
        master_state: TeleopState::Enabled,
    };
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

    // slave_receive: engage (about 1 s at the start pose), follow a slow motion, then a gap,
    // a replay, a bit flip, a truncation, a NaN setpoint and a far one.
    let mut script = Vec::new();
    stream(&mut script, 0, [0, 0], [0, 0], -10, 255);
    stream(&mut script, 0, [0, 0], [20, 0], -10, 100);
    script.extend([5, 10]); // 40 ms of silence: HOLD
    stream(&mut script, 0, [80, 0], [0, 0], -10, 255);
    script.extend([2, 3, 0x05, 0x00, 0x03, 4, 12, 6, 0]);
    script.push(7);
    script.extend(7u64.to_le_bytes());
    script.extend(t0.to_le_bytes());
    for v in [f64::NAN, 0.0, 1e300, 0.0] {
        script.extend(v.to_le_bytes());
    }
    script.extend([1, 0, 2]);
    stream(&mut script, 0, [2000, -1000], [0, 0], -10, 10);
    write(dir, "slave_receive", "engage-then-disturb", &script)?;
    let mut fast = Vec::new();
    stream(&mut fast, 0, [0, 0], [0, 0], -10, 255);
    stream(&mut fast, 0, [0, 0], [30000, -30000], -10, 50);
    write(dir, "slave_receive", "engaged-fast-velocity", &fast)?;
    let mut old = Vec::new();
    stream(&mut old, 0, [0, 0], [0, 0], -10, 255);
    stream(&mut old, 8, [10, 0], [0, 0], -30000, 20);
    stream(&mut old, 0, [0, 0], [0, 0], 30000, 20);
    write(dir, "slave_receive", "old-and-future-stamps", &old)?;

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
