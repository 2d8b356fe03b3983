//! One module per subcommand, plus the load options `run` and `load` share.

pub(crate) mod baseline;
pub(crate) mod load;
pub(crate) mod load_args;
pub(crate) mod run;

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;

/// Longest `--duration`, in seconds (about 115 days).
const MAX_DURATION_S: f64 = 1e7;

/// Parses `--duration`: seconds, > 0 (e.g. `0.5`, `20`).
pub(crate) fn parse_duration(s: &str) -> Result<Duration, String> {
    let secs: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a number of seconds"))?;
    if !(secs.is_finite() && secs > 0.0 && secs <= MAX_DURATION_S) {
        return Err(format!("{s} s is not in (0, {MAX_DURATION_S}] s"));
    }
    Duration::try_from_secs_f64(secs).map_err(|e| format!("{s} s: {e}"))
}

/// The `--report` file, created before the load starts so that a bad path fails at once
/// rather than after a long run.
pub(crate) struct ReportFile {
    path: PathBuf,
    file: File,
}

impl ReportFile {
    pub(crate) fn create(path: &Path) -> anyhow::Result<Self> {
        let file = File::create(path)
            .with_context(|| format!("cannot create the report file {}", path.display()))?;
        Ok(Self {
            path: path.to_owned(),
            file,
        })
    }

    pub(crate) fn write(mut self, value: &impl serde::Serialize) -> anyhow::Result<()> {
        let mut text = serde_json::to_string_pretty(value).context("cannot encode the report")?;
        text.push('\n');
        self.file
            .write_all(text.as_bytes())
            .and_then(|()| self.file.sync_all())
            .with_context(|| format!("cannot write the report file {}", self.path.display()))
    }
}
