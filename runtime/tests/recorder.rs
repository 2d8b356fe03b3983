//! MCAP recorder: write with the recorder, read back with the `mcap` crate.
#![allow(clippy::unwrap_used)]

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use serde::Serialize;
use station_runtime::recorder::{
    JsonType, Recorder, RecorderOptions, SubmitError, json_schema_object, read_recording,
    read_summary, unix_time_ns,
};

#[derive(Serialize)]
struct State {
    t_s: f64,
    q: [f64; 3],
    state: &'static str,
}

#[derive(Serialize)]
struct Timing {
    lateness_us: f64,
}

fn state_schema() -> serde_json::Value {
    json_schema_object(&[
        ("t_s", JsonType::Number),
        ("q", JsonType::NumberArray),
        ("state", JsonType::String),
    ])
}

#[test]
fn two_channels_round_trip_with_schemas_counts_and_monotonic_times() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("two.mcap");
    let rec = Recorder::create(&path).unwrap();
    let state = rec
        .add_channel("/slave/state", "SlaveState", &state_schema())
        .unwrap();
    let timing = rec
        .add_channel(
            "/slave/loop",
            "LoopTiming",
            &json_schema_object(&[("lateness_us", JsonType::Number)]),
        )
        .unwrap();
    assert_ne!(state, timing);
    // Re-adding the same topic and schema gives the same channel.
    assert_eq!(
        rec.add_channel("/slave/state", "SlaveState", &state_schema())
            .unwrap(),
        state
    );

    let handle = rec.handle();
    let t0 = 1_700_000_000_000_000_000u64;
    let producer = {
        let h = handle.clone();
        std::thread::spawn(move || {
            for k in 0..500u64 {
                h.submit_json(
                    timing,
                    t0 + k * 1_000_000,
                    &Timing {
                        lateness_us: k as f64,
                    },
                )
                .unwrap();
            }
        })
    };
    for k in 0..1_000u64 {
        let x = k as f64 * 1e-3;
        handle
            .submit_json(
                state,
                t0 + k * 1_000_000,
                &State {
                    t_s: x,
                    q: [x, -x, 0.5],
                    state: "enabled",
                },
            )
            .unwrap();
    }
    producer.join().unwrap();
    let report = rec.finish().unwrap();
    assert_eq!(report.written, 1_500);
    assert_eq!(report.dropped_full + report.dropped_closed, 0);

    // After finish, submissions are dropped and counted, not blocked.
    assert!(matches!(
        handle.submit(state, t0, b"{}".to_vec()),
        Err(SubmitError::Closed)
    ));
    assert_eq!(handle.dropped(), 1);

    // Read back with the mcap crate directly, independent of our helper.
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let stats = summary.stats.unwrap();
    assert_eq!(stats.message_count, 1_500);
    assert_eq!(stats.channel_count, 2);
    assert_eq!(stats.schema_count, 2);
    for ch in summary.channels.values() {
        assert_eq!(ch.message_encoding, "json");
        let schema = ch.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "jsonschema");
        let parsed: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
        assert_eq!(parsed["type"], "object");
    }
    let mut n = 0;
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        assert!(v.is_object());
        n += 1;
    }
    assert_eq!(n, 1_500);

    // And with the helper.
    let rec = read_recording(&path).unwrap();
    let s = &rec.summary;
    assert!(s.finished);
    assert_eq!(s.read_error, None);
    assert_eq!(s.message_count, 1_500);
    assert_eq!(s.stats_message_count, Some(1_500));
    assert_eq!(s.start_ns, Some(t0));
    assert_eq!(s.end_ns, Some(t0 + 999 * 1_000_000));
    let by_topic: Vec<_> = s
        .channels
        .iter()
        .map(|c| (c.topic.as_str(), c.schema_name.as_str(), c.message_count))
        .collect();
    assert_eq!(
        by_topic,
        [
            ("/slave/state", "SlaveState", 1_000),
            ("/slave/loop", "LoopTiming", 500)
        ]
    );
    for c in &s.channels {
        assert!(c.log_time_monotonic, "{}", c.topic);
        assert!(c.sequence_contiguous, "{}", c.topic);
        assert_eq!(c.schema_encoding, "jsonschema");
        assert_eq!(c.message_encoding, "json");
    }
    let states: Vec<_> = rec.on_topic("/slave/state").collect();
    assert_eq!(states.len(), 1_000);
    assert!(
        states
            .windows(2)
            .all(|w| w[0].log_time_ns < w[1].log_time_ns)
    );
    assert_eq!(states[10].json().unwrap()["q"][1], -0.01);
}

#[test]
fn full_queue_drops_and_counts_without_blocking() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("full.mcap");
    let rec = Recorder::create_with(
        &path,
        RecorderOptions {
            queue_capacity: 4,
            ..RecorderOptions::default()
        },
    )
    .unwrap();
    let ch = rec
        .add_channel("/x", "X", &json_schema_object(&[("v", JsonType::Integer)]))
        .unwrap();
    let h = rec.handle();
    let started = Instant::now();
    let mut ok = 0u64;
    let mut full = 0u64;
    for k in 0..20_000u64 {
        match h.submit_json(ch, k, &serde_json::json!({ "v": k })) {
            Ok(()) => ok += 1,
            Err(SubmitError::Full) => full += 1,
            Err(e) => panic!("{e}"),
        }
    }
    assert!(started.elapsed() < Duration::from_secs(2), "submit blocked");
    assert!(full > 0, "a 4-slot queue should overflow");
    let report = rec.finish().unwrap();
    assert_eq!(report.submitted, ok);
    assert_eq!(report.dropped_full, full);
    assert_eq!(report.written, ok);
    assert_eq!(read_summary(&path).unwrap().message_count, ok);
}

#[test]
fn dropping_the_recorder_finishes_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("drop.mcap");
    {
        let rec = Recorder::create(&path).unwrap();
        let ch = rec.add_channel("/a", "A", &state_schema()).unwrap();
        rec.handle()
            .submit(ch, 5, br#"{"t_s":0}"#.to_vec())
            .unwrap();
    }
    let s = read_summary(&path).unwrap();
    assert!(s.finished);
    assert_eq!(s.message_count, 1);
}

#[test]
fn bad_options_and_paths_are_typed_errors() {
    let dir = tempfile::tempdir().unwrap();
    assert!(
        Recorder::create_with(
            dir.path().join("a.mcap"),
            RecorderOptions {
                queue_capacity: 0,
                ..RecorderOptions::default()
            }
        )
        .is_err()
    );
    assert!(
        Recorder::create_with(
            dir.path().join("b.mcap"),
            RecorderOptions {
                flush_interval: Duration::ZERO,
                ..RecorderOptions::default()
            }
        )
        .is_err()
    );
    let err = Recorder::create(dir.path().join("no/such/dir/c.mcap")).unwrap_err();
    assert!(err.to_string().contains("no/such/dir"), "{err}");
    assert!(read_summary(dir.path().join("missing.mcap")).is_err());
}

/// A file whose writer never finished (copied after a flush while more messages are still
/// buffered, then torn in the middle of the next chunk) still yields every flushed message,
/// read leniently (no end magic required, stop at the first damaged record).
#[test]
fn unfinished_and_truncated_file_yields_flushed_messages() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("live.mcap");
    let rec = Recorder::create_with(
        &path,
        RecorderOptions {
            flush_interval: Duration::from_secs(3600),
            ..RecorderOptions::default()
        },
    )
    .unwrap();
    let ch = rec.add_channel("/s", "S", &state_schema()).unwrap();
    let h = rec.handle();
    for k in 0..300u64 {
        h.submit_json(ch, k, &serde_json::json!({"t_s": k}))
            .unwrap();
    }
    rec.flush().unwrap();
    let after_first_flush = std::fs::read(&path).unwrap();
    for k in 300..600u64 {
        h.submit_json(ch, k, &serde_json::json!({"t_s": k}))
            .unwrap();
    }
    rec.flush().unwrap();
    let after_second_flush = std::fs::read(&path).unwrap();
    for k in 600..700u64 {
        h.submit_json(ch, k, &serde_json::json!({"t_s": k}))
            .unwrap();
    }
    // Snapshot 1: what a kill right after the first flush leaves (no summary, no footer).
    let p1 = dir.path().join("snap1.mcap");
    std::fs::write(&p1, &after_first_flush).unwrap();
    let s1 = read_summary(&p1).unwrap();
    assert!(!s1.finished);
    assert_eq!(s1.message_count, 300);
    assert_eq!(s1.channels[0].message_count, 300);
    assert_eq!(s1.channels[0].schema_name, "S");

    // Snapshot 2: torn 20 bytes into the second chunk record (right after the first flush).
    let p_early = dir.path().join("snap_early.mcap");
    std::fs::write(
        &p_early,
        &after_second_flush[..after_first_flush.len() + 20],
    )
    .unwrap();
    let early = read_summary(&p_early).unwrap();
    assert_eq!(early.message_count, 300, "{early:?}");
    assert!(early.read_error.is_some());

    // Snapshot 3: torn half way between the two flushes.
    let torn_len =
        after_first_flush.len() + (after_second_flush.len() - after_first_flush.len()) / 2;
    let p2 = dir.path().join("snap2.mcap");
    std::fs::write(&p2, &after_second_flush[..torn_len]).unwrap();
    let r2 = read_recording(&p2).unwrap();
    assert!(!r2.summary.finished);
    // Everything flushed before the tear is there. With uncompressed chunks the mcap crate's
    // linear reader even recovers the complete messages at the start of a torn chunk; with zstd
    // the cut may fall in the (larger, uncompressed) message indexes after a complete chunk.
    let n = r2.summary.message_count;
    assert!((300..=600).contains(&n), "{:?}", r2.summary);
    assert!(r2.summary.read_error.is_some());
    assert!(r2.summary.channels[0].sequence_contiguous);
    for (k, m) in r2.messages.iter().enumerate() {
        assert_eq!(m.log_time_ns, k as u64);
        assert_eq!(m.json().unwrap()["t_s"], k as u64);
    }

    let report = rec.finish().unwrap();
    assert_eq!(report.written, 700);
    let s = read_summary(&path).unwrap();
    assert!(s.finished && s.message_count == 700);
}

const CHILD_ENV: &str = "STATION_RUNTIME_RECORDER_CHILD";

/// Not a test on its own: the body of the child process for `kill_9_loses_at_most_about_a_second`.
#[test]
fn recorder_child_process() {
    let Ok(path) = std::env::var(CHILD_ENV) else {
        return;
    };
    let rec = Recorder::create(&path).unwrap();
    let ch = rec.add_channel("/tick", "Tick", &state_schema()).unwrap();
    let h = rec.handle();
    println!("ready");
    let mut k = 0u64;
    loop {
        h.submit_json(ch, unix_time_ns(), &serde_json::json!({"t_s": k}))
            .unwrap();
        k += 1;
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// The recorder flushes a chunk at least once a second, so `kill -9` loses at most about a
/// second: a real child process is killed with SIGKILL and the file is read back.
#[test]
fn kill_9_loses_at_most_about_a_second() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("killed.mcap");
    let exe = std::env::current_exe().unwrap();
    let mut child = Command::new(exe)
        .args([
            "--exact",
            "recorder_child_process",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(CHILD_ENV, &path)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let mut lines = BufReader::new(stdout).lines();
    loop {
        let line = lines.next().unwrap().unwrap();
        if line.contains("ready") {
            break;
        }
    }
    std::thread::sleep(Duration::from_millis(3_500));
    let killed_at = unix_time_ns();
    child.kill().unwrap(); // SIGKILL on Unix
    child.wait().unwrap();

    let r = read_recording(&path).unwrap();
    let s = &r.summary;
    assert!(
        !s.finished,
        "a killed writer cannot have written the summary"
    );
    assert!(s.message_count > 100, "{s:?}");
    let end = s.end_ns.unwrap();
    let lost_s = (killed_at - end) as f64 * 1e-9;
    // Nominally at most the 1 s flush interval plus the time to write a chunk; the margin is for
    // a loaded CI machine.
    eprintln!("kill -9 lost {lost_s:.3} s of data");
    assert!(lost_s < 1.75, "lost {lost_s:.3} s of data");
    assert!(s.channels[0].log_time_monotonic && s.channels[0].sequence_contiguous);
}
