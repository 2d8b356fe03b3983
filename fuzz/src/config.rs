//! The station config parser: `toml::from_str` into the stations' own config types (what
//! `station_runtime::station::load_config` does with the file's text), their `validate`, and
//! the public loader `station_runtime::station::configure` on the same text.
//!
//! `MasterConfig` and `SlaveConfig` live in the binary crates (`master-station/src/config.rs`,
//! `slave-station/src/config.rs`) and no library exports them, so `lib.rs` compiles those two
//! files as modules of this crate (`#[path]`): the fuzzed types are the stations' own.

use std::fmt::Debug;
use std::path::PathBuf;

use control::nalgebra::{SVector, Vector2};
use station_runtime::station::{ConfigureError, StationArgs, StationConfig, configure};
use teleop::device::{SimMasterDevice, SimSlaveRobot};
use teleop::link::LinkRule;
use teleop::master::MasterCore;
use teleop::playout::Playout;
use teleop::slave::SlaveCore;

use crate::master_config::{Device, MasterConfig, Mode};
use crate::slave_config::SlaveConfig;

/// Every number in a TOML value, with its dotted key.
fn numbers(prefix: &str, v: &toml::Value, out: &mut Vec<(String, f64)>) {
    match v {
        toml::Value::Float(f) => out.push((prefix.to_owned(), *f)),
        toml::Value::Integer(i) => out.push((prefix.to_owned(), *i as f64)),
        toml::Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                numbers(&format!("{prefix}[{i}]"), x, out);
            }
        }
        toml::Value::Table(t) => {
            for (k, x) in t {
                numbers(&format!("{prefix}.{k}"), x, out);
            }
        }
        _ => {}
    }
}

/// What holds of any parsed config `c` of type `C`: it serialises, and the text parses back
/// to the same config (the summary and `--print-default-config` write configs out).
fn round_trip<C>(c: &C) -> String
where
    C: serde::Serialize + serde::de::DeserializeOwned + Debug,
{
    let text = toml::to_string_pretty(c).unwrap_or_else(|e| panic!("does not serialise: {e}"));
    let back: C = toml::from_str(&text).unwrap_or_else(|e| panic!("{e} in its own text:\n{text}"));
    // Debug, not PartialEq: a NaN the parser let through is equal to itself here.
    assert_eq!(format!("{back:?}"), format!("{c:?}"), "TOML round trip");
    text
}

/// A valid config holds no NaN or infinity anywhere.
fn all_finite(text: &str) {
    let value: toml::Value = toml::from_str(text).expect("round-tripped above");
    let mut out = Vec::new();
    numbers("", &value, &mut out);
    for (key, v) in out {
        assert!(v.is_finite(), "a valid config has {key} = {v}");
    }
}

/// The public loader agrees with parse + validate on the same text.
fn loader_agrees<C>(text: &str, parsed: Option<&C>, valid: bool)
where
    C: StationConfig + Debug,
{
    thread_local! {
        static PATH: PathBuf = std::env::temp_dir()
            .join(format!("teleop-fuzz-config-{}.toml", std::process::id()));
    }
    let path = PATH.with(Clone::clone);
    if std::fs::write(&path, text).is_err() {
        return;
    }
    let args = StationArgs {
        station_config: Some(path),
        ..StationArgs::default()
    };
    match (configure::<C>(&args, |_| {}), parsed) {
        (Ok(Some((c, rig))), Some(p)) => {
            assert!(valid, "configure accepted what validate refused");
            assert_eq!(format!("{c:?}"), format!("{p:?}"));
            let _ = rig;
        }
        (Ok(None), _) => panic!("configure printed instead of loading"),
        (Ok(Some(_)), None) => panic!("configure loaded what toml::from_str refused"),
        (Err(ConfigureError::File(_)), None) => {}
        (Err(ConfigureError::Invalid(_) | ConfigureError::Rig(_)), Some(_)) => {
            assert!(!valid, "configure refused what validate accepted")
        }
        (Err(e), p) => panic!("configure: {e} (parsed: {})", p.is_some()),
    }
}

/// The `config_slave` target.
pub fn slave_target(data: &[u8]) {
    // The loader reads the file with `read_to_string`: text that is not UTF-8 never gets
    // to the parser.
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let parsed = toml::from_str::<SlaveConfig>(text);
    let c = match parsed {
        Ok(c) => c,
        Err(e) => {
            let _ = e.to_string();
            loader_agrees::<SlaveConfig>(text, None, false);
            return;
        }
    };
    let own = round_trip(&c);
    let valid = c.validate().is_ok();
    loader_agrees(text, Some(&c), valid);
    if !valid {
        return;
    }
    all_finite(&own);
    // Everything the station builds from a valid config builds.
    let period_ns = 1_000_000_000 / u64::from(c.rate_hz);
    let lock = c
        .phase_lock()
        .unwrap_or_else(|e| panic!("valid, but phase lock: {e}"));
    if let Some(l) = lock {
        assert!(l.target_wait_ns() <= period_ns / 4);
    }
    let _ = Playout::<protocol::Setpoint>::new(c.playout, period_ns);
    let _ = c.publisher.options(period_ns, &c.rt.cpus);
    LinkRule::new(c.watchdog_budget_ms, c.link_rule, c.rate_hz)
        .unwrap_or_else(|e| panic!("valid, but link rule: {e}"));
    let model = control::paper::slave();
    // An unreachable start is an error the station reports (`initial_ee_m`), not a panic.
    if let Ok(q0) = model.inverse_kinematics(
        &Vector2::from(c.initial_ee_m),
        &SVector::<f64, 2>::new(0.0, 0.4),
    ) {
        let device = SimSlaveRobot::new(model, q0, c.pd(), c.plant_substeps as usize);
        let mut core = SlaveCore::new(&c.core_params(), model, Box::new(device))
            .unwrap_or_else(|e| panic!("valid, but the core refuses it: {e}"));
        let out = core.step(0.0, &teleop::slave::SlaveInput::default());
        assert!(out.q.iter().all(|v| v.is_finite()));
    }
}

/// The `config_master` target.
pub fn master_target(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let c = match toml::from_str::<MasterConfig>(text) {
        Ok(c) => c,
        Err(e) => {
            let _ = e.to_string();
            loader_agrees::<MasterConfig>(text, None, false);
            return;
        }
    };
    let own = round_trip(&c);
    let valid = c.validate().is_ok();
    loader_agrees(text, Some(&c), valid);
    if !valid {
        return;
    }
    all_finite(&own);
    let period_ns = 1_000_000_000 / u64::from(c.rate_hz);
    let _ = c.publisher.options(period_ns, &c.rt.cpus);
    LinkRule::new(c.watchdog_budget_ms, c.link_rule, c.rate_hz)
        .unwrap_or_else(|e| panic!("valid, but link rule: {e}"));
    let params = c.core_params();
    // The operator's path file is read only when one is named (never by the fuzzer: it
    // could name /dev/zero).
    if c.device == Device::External || !c.operator.path_csv.is_empty() {
        return;
    }
    let operator = match c.operator() {
        Ok(Some(op)) => op,
        other => panic!("valid, the W path, but operator() gave {:?}", other.is_ok()),
    };
    let q0 = control::paper::MASTER_Q0;
    let substeps = c.plant_substeps as usize;
    match c.mode {
        Mode::Tmi | Mode::Yoshikawa => {
            let robot = control::paper::master();
            let seed = SVector::from(q0);
            // A registration that puts the path out of reach is the station's error, not
            // a panic.
            if let Ok(dev) = SimMasterDevice::new(robot, seed, operator, c.registration(), substeps)
            {
                let core = MasterCore::new(&params, robot, Box::new(dev));
                assert!(core.is_ok(), "valid, but the core refuses it");
            }
        }
        Mode::Rehab => {
            let robot = control::paper::rehab();
            let seed = SVector::from([q0[0], q0[1]]);
            if let Ok(dev) = SimMasterDevice::new(robot, seed, operator, c.registration(), substeps)
            {
                let core = MasterCore::new(&params, robot, Box::new(dev));
                assert!(core.is_ok(), "valid, but the core refuses it");
            }
        }
    }
}
