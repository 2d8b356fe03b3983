//! The impairment relay's parsers: profiles (`Profile::from_toml`, what `--profile FILE` and
//! the presets go through), `KEY=VALUE` settings (`Settings::set`) and the control channel's
//! command lines (`control::execute`).
//!
//! What is checked of an accepted profile or setting goes beyond the parser's own
//! `validate`: the relay must be able to *run* it, so every time it schedules (an outage's
//! start and end, a change's ramp, a chunk's departure) must be a time the relay can sleep
//! until (`Link::instant` converts seconds with `Duration::from_secs_f64`, which panics on
//! a value too large).

use std::time::{Duration, Instant};

use teleop_relay::control::execute;
use teleop_relay::link::Link;
use teleop_relay::model::{Carriage, Fate, Impairment, Shaper};
use teleop_relay::profile::{
    DIRECTION_NAMES, Profile, ProfileError, Settings, validate_impairment,
};

/// A time `t_s` seconds after the relay started is one it can sleep until.
pub fn check_time(what: &str, t_s: f64) {
    assert!(t_s.is_finite(), "{what}: {t_s} s");
    let ok = Duration::try_from_secs_f64(t_s.max(0.0))
        .ok()
        .and_then(|d| Instant::now().checked_add(d))
        .is_some();
    assert!(
        ok,
        "{what}: {t_s} s is no instant (Link::instant would panic)"
    );
}

/// An impairment the validation accepted shapes traffic without NaN or impossible times:
/// a chunk leaves at a finite time no earlier than it came, and the relay can sleep until
/// then.
pub fn check_impairment_runs(imp: &Impairment, prefix: &str) {
    for carriage in [Carriage::Stream, Carriage::Datagram] {
        let mut shaper = Shaper::new(imp.clone(), carriage, 7, 0);
        let mut now_s = 0.0;
        for k in 0..64usize {
            // A burst of big chunks, then small ones spread out.
            let len = if k < 32 { 65_535 } else { 64 };
            now_s += if k < 32 { 0.0 } else { 0.001 };
            match shaper.admit(now_s, len) {
                Fate::Forward {
                    at_s,
                    copies,
                    pause_reader_until_s,
                    ..
                } => {
                    check_time(&format!("{prefix}: chunk {k} leaves"), at_s);
                    assert!(
                        at_s >= now_s,
                        "{prefix}: chunk {k} leaves at {at_s} < {now_s}"
                    );
                    assert!(copies == 1 || copies == 2);
                    if let Some(t) = pause_reader_until_s {
                        check_time(&format!("{prefix}: reader paused"), t);
                    }
                }
                Fate::Drop(_) => assert_eq!(carriage, Carriage::Datagram, "a stream drops"),
            }
        }
    }
}

/// What holds of a profile `from_toml` accepted.
pub fn check_profile(p: &Profile) {
    p.validate()
        .unwrap_or_else(|e| panic!("accepted, then invalid: {e}"));
    for (d, imp) in p.start.iter().enumerate() {
        validate_impairment(imp, DIRECTION_NAMES[d]).expect("validated");
        check_impairment_runs(imp, DIRECTION_NAMES[d]);
    }
    assert!(
        p.outages.windows(2).all(|w| w[0].at_s <= w[1].at_s),
        "outages unsorted"
    );
    assert!(
        p.changes.windows(2).all(|w| w[0].at_s <= w[1].at_s),
        "changes unsorted"
    );
    for (i, o) in p.outages.iter().enumerate() {
        check_time(&format!("outage[{i}] start"), o.at_s);
        check_time(&format!("outage[{i}] end"), o.at_s + o.for_s);
    }
    let mut from = p.start.clone();
    for (i, c) in p.changes.iter().enumerate() {
        check_time(&format!("change[{i}] start"), c.at_s);
        check_time(&format!("change[{i}] end"), c.at_s + c.ramp_s);
        // Every impairment on the ramp is valid too (the timeline interpolates).
        for d in 0..2 {
            for f in [0.0, 0.25, 0.5, 1.0] {
                let mid = from[d].lerp(&c.to[d], f);
                validate_impairment(&mid, &format!("change[{i}] at {f}"))
                    .unwrap_or_else(|e| panic!("a ramp passes through an invalid link: {e}"));
            }
        }
        from = c.to.clone();
    }
}

/// The `relay_profile` target: the TOML text of a profile, then `KEY=VALUE` settings on
/// its upward impairment.
pub fn profile_target(data: &[u8]) {
    // Profiles are read with `read_to_string`: not UTF-8, not parsed.
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let (toml_text, settings) = text.split_once("\n#SET\n").unwrap_or((text, ""));
    match Profile::from_toml(toml_text, "fuzz") {
        Ok(p) => {
            check_profile(&p);
            let mut s = Settings::default();
            let mut imp = p.start[0].clone();
            for pair in settings.split_whitespace() {
                let Some((k, v)) = pair.split_once('=') else {
                    continue;
                };
                if s.set(k, v, &imp).is_ok() {
                    let mut next = imp.clone();
                    s.apply_to(&mut next);
                    if validate_impairment(&next, "up").is_ok() {
                        check_impairment_runs(&next, "set");
                        imp = next;
                    }
                }
            }
        }
        Err(e) => {
            let _ = e.to_string();
            assert!(
                matches!(e, ProfileError::Parse { .. } | ProfileError::Invalid { .. }),
                "{e:?}"
            );
        }
    }
}

/// The `relay_control` target: command lines on a fresh link; every answer is one line and
/// the link never holds an impairment it cannot run.
pub fn control_target(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let link = Link::new(
        Carriage::Datagram,
        [Impairment::default(), Impairment::default()],
        1,
    );
    for line in text.lines().take(64) {
        // `profile PATH` reads a file: the fuzzer could name /dev/zero.
        if line.split_whitespace().next() == Some("profile") {
            continue;
        }
        let before = link.impairments();
        let answer = execute(&link, line);
        assert!(!answer.contains('\n'), "a multi-line answer to {line:?}");
        let after = link.impairments();
        if after == before {
            continue;
        }
        for (d, imp) in after.iter().enumerate() {
            validate_impairment(imp, DIRECTION_NAMES[d])
                .unwrap_or_else(|e| panic!("after {line:?} the link holds {e}"));
            check_impairment_runs(imp, DIRECTION_NAMES[d]);
        }
    }
}
