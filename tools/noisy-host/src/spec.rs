//! What load to apply: [`LoadSpec`], its presets ([`Profile`]) and its checks.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::LoadError;

/// Most hog threads a spec may ask for (far more than any machine this is meant for).
pub const MAX_HOGS: u32 = 256;
/// Longest steal burst, in milliseconds. A burst holds a whole CPU at SCHED_FIFO 99; on every
/// CPU at once, even stopping the load waits for it.
pub const MAX_STEAL_BURST_MS: f64 = 1_000.0;
/// Longest process stall, in milliseconds.
pub const MAX_STALL_MS: f64 = 60_000.0;
/// Shortest mean pause between two steal bursts or two stalls, in milliseconds.
pub const MIN_EVERY_MS: f64 = 1.0;
/// Longest mean pause between two steal bursts or two stalls (one day), in milliseconds.
pub const MAX_EVERY_MS: f64 = 86_400_000.0;
/// Highest probe / baseline loop rate, in Hz.
pub const MAX_RATE_HZ: u32 = 20_000;
/// Period over which a hog applies its duty cycle, in milliseconds.
pub const HOG_PERIOD_MS: f64 = 10.0;
/// Default probe rate, in Hz (the stations' control rate).
pub const DEFAULT_PROBE_RATE_HZ: u32 = 1_000;

/// Bytes of a process name the kernel keeps in `/proc/PID/comm` (TASK_COMM_LEN - 1).
pub const COMM_LEN: usize = 15;

/// A range of milliseconds `min_ms..max_ms` (both included), drawn from uniformly.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MsRange {
    /// Shortest, in milliseconds (>= 0).
    pub min_ms: f64,
    /// Longest, in milliseconds (>= `min_ms`).
    pub max_ms: f64,
}

impl MsRange {
    /// `min_ms..max_ms`, unchecked (see [`MsRange::check`]).
    #[must_use]
    pub const fn new(min_ms: f64, max_ms: f64) -> Self {
        Self { min_ms, max_ms }
    }

    /// Mean of the uniform distribution over the range, in milliseconds.
    #[must_use]
    pub fn mean_ms(&self) -> f64 {
        0.5 * (self.min_ms + self.max_ms)
    }

    /// Checks `0 <= min <= max <= limit_ms`, all finite; `field` names the option in the error.
    pub fn check(&self, field: &'static str, limit_ms: f64) -> Result<(), LoadError> {
        let invalid = |reason: String| Err(LoadError::Invalid { field, reason });
        if !self.min_ms.is_finite() || !self.max_ms.is_finite() {
            return invalid(format!("{self} is not a finite range"));
        }
        if self.min_ms < 0.0 {
            return invalid(format!("{self}: MIN must be >= 0 ms"));
        }
        if self.min_ms > self.max_ms {
            return invalid(format!(
                "{self}: MIN must not exceed MAX (write it as MIN..MAX)"
            ));
        }
        if self.max_ms > limit_ms {
            return invalid(format!("{self}: MAX must be <= {limit_ms} ms"));
        }
        Ok(())
    }
}

impl fmt::Display for MsRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}..{}", self.min_ms, self.max_ms)
    }
}

/// Parses `MIN..MAX` in milliseconds (`2..25`, `0.5..3`), or one number `N` for `N..N`.
/// Only the syntax is checked here; [`MsRange::check`] checks the values.
impl FromStr for MsRange {
    type Err = LoadError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let number = |t: &str| {
            t.trim().parse::<f64>().map_err(|_| LoadError::Invalid {
                field: "range",
                reason: format!("{s:?} is not MIN..MAX in milliseconds (e.g. 2..25)"),
            })
        };
        match s.split_once("..") {
            Some((lo, hi)) => Ok(Self::new(number(lo)?, number(hi)?)),
            None => {
                let v = number(s)?;
                Ok(Self::new(v, v))
            }
        }
    }
}

/// A preset load.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Profile {
    /// No load: only the probe runs (the side-by-side baseline).
    Quiet,
    /// CPU contention plus hypervisor steal: one hog per CPU at duty 0.5, and steal bursts of
    /// 2..25 ms every ~200 ms on every CPU. Meant to reproduce a host on which a bare 1 kHz
    /// loop sees a p99 of a few milliseconds and a max of tens of milliseconds.
    Noisy,
    /// `Noisy` plus 5..40 ms SIGSTOP stalls of `master-station` or `slave-station` every ~3 s.
    Hostile,
}

impl Profile {
    /// Every profile, mildest first.
    pub const ALL: [Self; 3] = [Self::Quiet, Self::Noisy, Self::Hostile];

    /// The name on the command line and in reports.
    #[must_use]
    pub const fn name(self) -> &'static str {
        match self {
            Self::Quiet => "quiet",
            Self::Noisy => "noisy",
            Self::Hostile => "hostile",
        }
    }
}

impl fmt::Display for Profile {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Profile {
    type Err = LoadError;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Self::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| LoadError::UnknownProfile { name: s.to_owned() })
    }
}

/// What load to apply. `Default` is no load at all (the probe still runs at 1 kHz).
///
/// Field names carry their units; `#[serde(deny_unknown_fields)]` makes a misspelt key an
/// error rather than a silent default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoadSpec {
    /// Busy threads at normal priority (SCHED_OTHER, the process's nice), 0 for none.
    pub hogs: u32,
    /// Fraction of every 10 ms each hog is busy, in (0, 1]; it sleeps the rest.
    pub hog_duty: f64,
    /// Emulated hypervisor steal: one thread per allowed CPU, pinned, at SCHED_FIFO 99.
    pub steal: bool,
    /// Length of one steal burst, uniform in this range, in milliseconds.
    pub steal_ms: MsRange,
    /// Mean of the exponential pause between two bursts on one CPU, in milliseconds.
    pub steal_every_ms: f64,
    /// Names of the processes to stall (compared with `/proc/PID/comm` on the first 15
    /// bytes); empty for none.
    pub stall: Vec<String>,
    /// Length of one stall (SIGSTOP to SIGCONT), uniform in this range, in milliseconds.
    pub stall_ms: MsRange,
    /// Mean of the exponential pause between two stalls, in milliseconds.
    pub stall_every_ms: f64,
    /// Seed of every random interval and length; `None` takes one from the clock (the report
    /// gives the one used).
    pub seed: Option<u64>,
    /// Rate of the probe (a bare sleep loop at normal priority that measures its lateness
    /// while the load runs), in Hz; 0 for no probe.
    pub probe_rate_hz: u32,
}

impl Default for LoadSpec {
    fn default() -> Self {
        Self {
            hogs: 0,
            hog_duty: 1.0,
            steal: false,
            steal_ms: MsRange::new(2.0, 25.0),
            steal_every_ms: 200.0,
            stall: Vec::new(),
            stall_ms: MsRange::new(5.0, 40.0),
            stall_every_ms: 3_000.0,
            seed: None,
            probe_rate_hz: DEFAULT_PROBE_RATE_HZ,
        }
    }
}

impl LoadSpec {
    /// The preset called `name` (`quiet`, `noisy` or `hostile`).
    pub fn profile(name: &str) -> Result<Self, LoadError> {
        Ok(Self::for_profile(name.parse()?))
    }

    /// The preset `profile`. `noisy` and `hostile` start one hog per CPU this process may run
    /// on (its affinity mask).
    #[must_use]
    pub fn for_profile(profile: Profile) -> Self {
        let quiet = Self::default();
        match profile {
            Profile::Quiet => quiet,
            Profile::Noisy => Self {
                hogs: u32::try_from(crate::allowed_cpu_count()).unwrap_or(1),
                hog_duty: 0.5,
                steal: true,
                steal_ms: MsRange::new(2.0, 25.0),
                steal_every_ms: 200.0,
                ..quiet
            },
            Profile::Hostile => Self {
                stall: vec!["master-station".to_owned(), "slave-station".to_owned()],
                stall_ms: MsRange::new(5.0, 40.0),
                stall_every_ms: 3_000.0,
                ..Self::for_profile(Profile::Noisy)
            },
        }
    }

    /// True if the spec applies no load at all (the probe may still run).
    #[must_use]
    pub fn is_idle(&self) -> bool {
        self.hogs == 0 && !self.steal && self.stall.is_empty()
    }

    /// Checks every field against its documented range.
    pub fn check(&self) -> Result<(), LoadError> {
        let invalid =
            |field: &'static str, reason: String| Err(LoadError::Invalid { field, reason });
        if self.hogs > MAX_HOGS {
            return invalid("hogs", format!("{} is more than {MAX_HOGS}", self.hogs));
        }
        if !(self.hog_duty.is_finite() && self.hog_duty > 0.0 && self.hog_duty <= 1.0) {
            return invalid(
                "hog_duty",
                format!(
                    "{} is not in (0, 1] (a fraction of every 10 ms)",
                    self.hog_duty
                ),
            );
        }
        self.steal_ms.check("steal_ms", MAX_STEAL_BURST_MS)?;
        check_every("steal_every_ms", self.steal_every_ms)?;
        if self.steal && self.steal_ms.mean_ms() > self.steal_every_ms {
            return invalid(
                "steal_every_ms",
                format!(
                    "{} ms is shorter than the mean burst ({} ms): steal would hold each CPU more \
                     than half of the time",
                    self.steal_every_ms,
                    self.steal_ms.mean_ms()
                ),
            );
        }
        for name in &self.stall {
            if name.is_empty() || name.contains('/') || name.contains('\0') {
                return invalid(
                    "stall",
                    format!("{name:?} is not a process name (non-empty, no '/')"),
                );
            }
        }
        self.stall_ms.check("stall_ms", MAX_STALL_MS)?;
        check_every("stall_every_ms", self.stall_every_ms)?;
        if self.probe_rate_hz > MAX_RATE_HZ {
            return invalid(
                "probe_rate_hz",
                format!("{} Hz is above {MAX_RATE_HZ} Hz", self.probe_rate_hz),
            );
        }
        Ok(())
    }
}

fn check_every(field: &'static str, ms: f64) -> Result<(), LoadError> {
    if ms.is_finite() && (MIN_EVERY_MS..=MAX_EVERY_MS).contains(&ms) {
        Ok(())
    } else {
        Err(LoadError::Invalid {
            field,
            reason: format!("{ms} ms is not in {MIN_EVERY_MS}..={MAX_EVERY_MS} ms"),
        })
    }
}

/// `name` cut to what the kernel keeps of a process name (the first 15 bytes).
#[must_use]
pub fn comm_prefix(name: &str) -> &[u8] {
    let bytes = name.as_bytes();
    &bytes[..bytes.len().min(COMM_LEN)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_is_no_load_and_valid() {
        let spec = LoadSpec::default();
        assert!(spec.is_idle());
        spec.check().expect("default");
        assert_eq!(LoadSpec::profile("quiet").expect("quiet"), spec);
    }

    #[test]
    fn profiles_are_valid_and_nest() {
        let noisy = LoadSpec::profile("noisy").expect("noisy");
        noisy.check().expect("noisy valid");
        assert!(noisy.hogs >= 1 && noisy.steal && noisy.stall.is_empty());
        assert_eq!(noisy.hog_duty, 0.5);
        let hostile = LoadSpec::profile("hostile").expect("hostile");
        hostile.check().expect("hostile valid");
        assert_eq!(hostile.stall, ["master-station", "slave-station"]);
        assert_eq!(
            LoadSpec {
                stall: Vec::new(),
                ..hostile
            },
            noisy
        );
        assert!(matches!(
            LoadSpec::profile("nope"),
            Err(LoadError::UnknownProfile { .. })
        ));
    }

    #[test]
    fn ranges_parse_and_bad_ones_are_refused() {
        let r: MsRange = "2..25".parse().expect("2..25");
        assert_eq!(r, MsRange::new(2.0, 25.0));
        assert_eq!("7".parse::<MsRange>().expect("7"), MsRange::new(7.0, 7.0));
        assert!("2-25".parse::<MsRange>().is_err());
        assert!("..3".parse::<MsRange>().is_err());
        let backwards: MsRange = "30..2".parse().expect("syntax is fine");
        assert!(backwards.check("steal_ms", MAX_STEAL_BURST_MS).is_err());
        assert!(MsRange::new(-1.0, 2.0).check("x", 10.0).is_err());
        assert!(MsRange::new(1.0, f64::NAN).check("x", 10.0).is_err());
        assert!(MsRange::new(1.0, 11.0).check("x", 10.0).is_err());
    }

    #[test]
    fn bad_fields_are_refused() {
        let ok = LoadSpec::default();
        for bad in [
            LoadSpec {
                hog_duty: 2.0,
                ..ok.clone()
            },
            LoadSpec {
                hog_duty: 0.0,
                ..ok.clone()
            },
            LoadSpec {
                hogs: MAX_HOGS + 1,
                ..ok.clone()
            },
            LoadSpec {
                steal_every_ms: 0.5,
                ..ok.clone()
            },
            LoadSpec {
                steal: true,
                steal_ms: MsRange::new(20.0, 30.0),
                steal_every_ms: 10.0,
                ..ok.clone()
            },
            LoadSpec {
                stall: vec![String::new()],
                ..ok.clone()
            },
            LoadSpec {
                probe_rate_hz: MAX_RATE_HZ + 1,
                ..ok.clone()
            },
        ] {
            assert!(bad.check().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn spec_json_rejects_typos() {
        let spec: LoadSpec = serde_json::from_str(r#"{"hogs": 2}"#).expect("partial spec");
        assert_eq!(spec.hogs, 2);
        assert!(serde_json::from_str::<LoadSpec>(r#"{"hog": 2}"#).is_err());
    }

    #[test]
    fn comm_is_compared_on_15_bytes() {
        assert_eq!(comm_prefix("master-station"), b"master-station");
        assert_eq!(comm_prefix("a-very-long-process-name"), b"a-very-long-pro");
    }
}
