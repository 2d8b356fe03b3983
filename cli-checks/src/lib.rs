//! Checks of a station binary's command line that both stations' `tests/cli.rs` share: `--help`
//! lists the common flags, `--print-default-config` prints a configuration that loads back
//! through `--station-config`, and a typo in it is an error, not a panic.
//!
//! Test support: the checks panic (assert) when the binary misbehaves.
//!
//! ```no_run
//! // In a station's tests: `Station::new(env!("CARGO_BIN_EXE_master-station"))`.
//! let station = cli_checks::Station::new("target/release/master-station");
//! station.assert_help_lists(&["--controller"]);
//! station.assert_default_config_loads_and_typos_fail();
//! ```
//!
//! What this crate must not do: depend on anything (as a dev-dependency of both stations, a
//! dependency here would change their feature resolution).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Flags every station's `--help` lists (the Zenoh and station flags both binaries take).
pub const STATION_FLAGS: [&str; 7] = [
    "--mode",
    "--connect",
    "--listen",
    "--rig",
    "--record",
    "--summary",
    "--duration",
];

/// A station binary under test.
#[derive(Debug, Clone, Copy)]
pub struct Station {
    exe: &'static str,
}

impl Station {
    /// The binary at `exe`, normally `env!("CARGO_BIN_EXE_<name>")`.
    #[must_use]
    pub const fn new(exe: &'static str) -> Self {
        Self { exe }
    }

    /// The binary's file name, for messages and temporary paths.
    #[must_use]
    pub fn name(&self) -> &str {
        Path::new(self.exe)
            .file_name()
            .and_then(|n| n.to_str())
            .unwrap_or(self.exe)
    }

    /// Runs the binary with `args` to completion. Panics if it cannot be started.
    #[must_use]
    pub fn run(&self, args: &[&str]) -> Output {
        Command::new(self.exe)
            .args(args)
            .output()
            .unwrap_or_else(|e| panic!("{} does not run: {e}", self.name()))
    }

    /// A directory for one test's files, `<temp>/<binary>-<tag>-<pid>`, created if missing.
    #[must_use]
    pub fn temp_dir(&self, tag: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("{}-{tag}-{}", self.name(), std::process::id()));
        std::fs::create_dir_all(&dir)
            .unwrap_or_else(|e| panic!("cannot create {}: {e}", dir.display()));
        dir
    }

    /// Asserts that `--help` succeeds and lists every one of [`STATION_FLAGS`] and `extra`.
    pub fn assert_help_lists(&self, extra: &[&str]) {
        let o = self.run(&["--help"]);
        assert!(o.status.success(), "{} --help failed", self.name());
        let text = String::from_utf8_lossy(&o.stdout);
        for flag in STATION_FLAGS.iter().chain(extra) {
            assert!(text.contains(flag), "{} --help lacks {flag}", self.name());
        }
    }

    /// Asserts that `--print-default-config` prints a configuration that loads back through
    /// `--station-config`, and that the same file with `rate_hz` misspelt is refused with an
    /// error, not a panic.
    pub fn assert_default_config_loads_and_typos_fail(&self) {
        let o = self.run(&["--print-default-config"]);
        assert!(
            o.status.success(),
            "{} --print-default-config failed",
            self.name()
        );
        let dir = self.temp_dir("cli");
        let file = dir.join("station.toml");
        let write = |text: &[u8]| {
            std::fs::write(&file, text)
                .unwrap_or_else(|e| panic!("cannot write {}: {e}", file.display()));
        };
        write(&o.stdout);
        let file_s = file.to_str().expect("temporary path is UTF-8");
        let again = self.run(&["--station-config", file_s, "--print-default-config"]);
        assert!(
            again.status.success(),
            "the default config does not load back: {}",
            String::from_utf8_lossy(&again.stderr)
        );
        let default = String::from_utf8_lossy(&o.stdout);
        assert!(default.contains("rate_hz"), "no rate_hz in {default}");
        write(default.replacen("rate_hz", "rate_hzz", 1).as_bytes());
        let bad = self.run(&["--station-config", file_s, "--duration", "0.1"]);
        let stderr = String::from_utf8_lossy(&bad.stderr);
        assert!(!bad.status.success(), "a typo was accepted: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
