//! Profiles: the impairments of both directions, scheduled outages and changes over time, from
//! a TOML file, a shipped preset or the command line.
//!
//! ```toml
//! description = "what this link is like"
//! seed = 1                      # optional; --seed wins
//!
//! [link]                        # both directions
//! delay_ms = 25.0
//! jitter_ms = 8.0
//! jitter_distribution = "normal"   # uniform | normal | pareto
//! jitter_correlation = 0.5
//! loss = 0.005
//! [link.gilbert_elliott]        # netem's gemodel p r 1-h 1-k
//! p = 0.001
//! r = 0.3
//! bad_loss = 1.0
//! [link.rate]
//! mbit_s = 20.0
//! burst_kb = 16.0
//! queue_kb = 256.0
//!
//! [up]                          # toward --forward (master -> slave when the master dials)
//! delay_ms = 30.0               # only the fields given override [link]
//!
//! [[outage]]
//! at_s = 20.0
//! for_s = 2.0
//! direction = "both"            # up | down | both
//! kind = "partition"            # partition (silent) | reset (connections closed)
//!
//! [[change]]                    # from at_s on, reached after ramp_s (linear)
//! at_s = 30.0
//! ramp_s = 10.0
//! link = { delay_ms = 150.0 }
//! ```
//!
//! Every field is checked; an error names it (`up.loss = 1.5: a probability in [0, 1]`).

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::model::{Distribution, GilbertElliott, Impairment, Rate, TcpRecovery};

/// The shipped presets: name, TOML text.
pub const PRESETS: &[(&str, &str)] = &[
    ("wifi", include_str!("../presets/wifi.toml")),
    ("campus", include_str!("../presets/campus.toml")),
    ("cellular", include_str!("../presets/cellular.toml")),
    ("congested", include_str!("../presets/congested.toml")),
    ("satellite", include_str!("../presets/satellite.toml")),
    (
        "intercontinental",
        include_str!("../presets/intercontinental.toml"),
    ),
];

/// A profile that cannot be used.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ProfileError {
    /// The file could not be read.
    #[error("reading profile {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// Not TOML, or a key that does not exist, or a value of the wrong type.
    #[error("profile {origin}: {message}")]
    Parse {
        /// File or preset name.
        origin: String,
        /// The parser's message (it names the key and the line).
        message: String,
    },
    /// A value out of range.
    #[error("{field} = {value}: {rule}")]
    Invalid {
        /// The field, e.g. `up.loss` or `outage[1].for_s`.
        field: String,
        /// The value given.
        value: String,
        /// What it must be.
        rule: &'static str,
    },
    /// No such preset.
    #[error(
        "no preset named {0:?} (presets: wifi, campus, cellular, congested, satellite, intercontinental)"
    )]
    NoPreset(String),
    /// A `KEY=VALUE` setting that cannot be applied.
    #[error("{0}")]
    Setting(String),
}

/// Some impairment fields; the ones given override.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Settings {
    /// Fixed one-way delay, ms.
    pub delay_ms: Option<f64>,
    /// Jitter, ms.
    pub jitter_ms: Option<f64>,
    /// uniform, normal or pareto.
    pub jitter_distribution: Option<Distribution>,
    /// Correlation of successive jitter offsets.
    pub jitter_correlation: Option<f64>,
    /// Shape of the Pareto jitter (> 2).
    pub pareto_shape: Option<f64>,
    /// Random loss probability.
    pub loss: Option<f64>,
    /// Correlation of successive loss draws.
    pub loss_correlation: Option<f64>,
    /// Burst loss.
    pub gilbert_elliott: Option<GilbertElliott>,
    /// Duplication probability (UDP).
    pub duplicate: Option<f64>,
    /// Reordering probability (UDP).
    pub reorder: Option<f64>,
    /// Rate limit.
    pub rate: Option<Rate>,
    /// TCP's minimum retransmission timeout, ms.
    pub rto_ms: Option<f64>,
    /// rack or rto: how a lost TCP chunk is recovered.
    pub tcp_loss_recovery: Option<TcpRecovery>,
}

impl Settings {
    /// Writes the fields given onto `imp`.
    pub fn apply_to(&self, imp: &mut Impairment) {
        macro_rules! set {
            ($($f:ident),*) => { $( if let Some(v) = self.$f { imp.$f = v; } )* };
        }
        set!(
            delay_ms,
            jitter_ms,
            jitter_distribution,
            jitter_correlation,
            pareto_shape,
            loss,
            loss_correlation,
            duplicate,
            reorder,
            rto_ms,
            tcp_loss_recovery
        );
        // A model that can do nothing ("off" on the control channel) is no model. Anything
        // else is kept, out-of-range values too, for the validation to name them.
        if let Some(ge) = self.gilbert_elliott {
            imp.gilbert_elliott = (ge.p != 0.0 || ge.good_loss != 0.0).then_some(ge);
        }
        if let Some(rate) = self.rate {
            imp.rate = (rate.mbit_s != 0.0).then_some(rate);
        }
    }

    /// Sets one field from `KEY=VALUE` text (the control channel's `set` and the command
    /// line): `delay_ms=150`, `jitter_distribution=pareto`, `gilbert_elliott=off`,
    /// `rate=off`, `rate.mbit_s=5`, `gilbert_elliott.p=0.01`.
    pub fn set(
        &mut self,
        key: &str,
        value: &str,
        current: &Impairment,
    ) -> Result<(), ProfileError> {
        let num = || -> Result<f64, ProfileError> {
            value
                .parse::<f64>()
                .map_err(|_| ProfileError::Setting(format!("{key}={value}: not a number")))
        };
        match key {
            "delay_ms" => self.delay_ms = Some(num()?),
            "jitter_ms" => self.jitter_ms = Some(num()?),
            "jitter_correlation" => self.jitter_correlation = Some(num()?),
            "pareto_shape" => self.pareto_shape = Some(num()?),
            "loss" => self.loss = Some(num()?),
            "loss_correlation" => self.loss_correlation = Some(num()?),
            "duplicate" => self.duplicate = Some(num()?),
            "reorder" => self.reorder = Some(num()?),
            "rto_ms" => self.rto_ms = Some(num()?),
            "tcp_loss_recovery" => {
                self.tcp_loss_recovery = Some(match value {
                    "rack" => TcpRecovery::Rack,
                    "rto" => TcpRecovery::Rto,
                    _ => {
                        return Err(ProfileError::Setting(format!("{key}={value}: rack or rto")));
                    }
                })
            }
            "jitter_distribution" => {
                self.jitter_distribution = Some(match value {
                    "uniform" => Distribution::Uniform,
                    "normal" => Distribution::Normal,
                    "pareto" => Distribution::Pareto,
                    _ => {
                        return Err(ProfileError::Setting(format!(
                            "{key}={value}: uniform, normal or pareto"
                        )));
                    }
                })
            }
            "gilbert_elliott" | "rate" if value == "off" => {
                // An explicit "off" is a zero-effect model; apply_to keeps None for absent.
                if key == "rate" {
                    self.rate = Some(Rate::OFF);
                } else {
                    self.gilbert_elliott = Some(GilbertElliott {
                        p: 0.0,
                        r: 1.0,
                        bad_loss: 0.0,
                        good_loss: 0.0,
                    });
                }
            }
            k if k.starts_with("gilbert_elliott.") => {
                let mut ge =
                    self.gilbert_elliott
                        .or(current.gilbert_elliott)
                        .unwrap_or(GilbertElliott {
                            p: 0.0,
                            r: 1.0,
                            bad_loss: 1.0,
                            good_loss: 0.0,
                        });
                let v = num()?;
                match &k["gilbert_elliott.".len()..] {
                    "p" => ge.p = v,
                    "r" => ge.r = v,
                    "bad_loss" => ge.bad_loss = v,
                    "good_loss" => ge.good_loss = v,
                    _ => return Err(ProfileError::Setting(format!("no field {k}"))),
                }
                self.gilbert_elliott = Some(ge);
            }
            k if k.starts_with("rate.") => {
                let mut rate = self.rate.or(current.rate).unwrap_or(Rate::OFF);
                let v = num()?;
                match &k["rate.".len()..] {
                    "mbit_s" => rate.mbit_s = v,
                    "burst_kb" => rate.burst_kb = v,
                    "queue_kb" => rate.queue_kb = v,
                    _ => return Err(ProfileError::Setting(format!("no field {k}"))),
                }
                self.rate = Some(rate);
            }
            _ => return Err(ProfileError::Setting(format!("no setting named {key:?}"))),
        }
        Ok(())
    }
}

/// Which direction(s) an outage or a setting applies to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Which {
    /// Toward `--forward`.
    Up,
    /// Back toward the side that dialled the relay.
    Down,
    /// Both.
    #[default]
    Both,
}

impl Which {
    /// Whether it covers direction `d` (0 up, 1 down).
    pub fn covers(self, d: usize) -> bool {
        matches!(
            (self, d),
            (Which::Both, _) | (Which::Up, 0) | (Which::Down, 1)
        )
    }

    /// Parses `up`, `down` or `both`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "up" => Some(Which::Up),
            "down" => Some(Which::Down),
            "both" => Some(Which::Both),
            _ => None,
        }
    }
}

/// What an outage does.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OutageKind {
    /// Silent: nothing gets through, sockets stay up (TCP: data waits and is retransmitted
    /// after the outage with TCP's back-off; UDP: datagrams are dropped).
    #[default]
    Partition,
    /// Connections are closed at its start and refused until its end.
    Reset,
}

/// A scheduled outage.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Outage {
    /// Start, seconds after the relay started.
    pub at_s: f64,
    /// Length, seconds.
    pub for_s: f64,
    /// Which direction(s).
    #[serde(default)]
    pub direction: Which,
    /// Partition or reset.
    #[serde(default)]
    pub kind: OutageKind,
}

#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ChangeFile {
    at_s: f64,
    #[serde(default)]
    ramp_s: f64,
    #[serde(default)]
    link: Settings,
    #[serde(default)]
    up: Settings,
    #[serde(default)]
    down: Settings,
}

#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ProfileFile {
    description: Option<String>,
    seed: Option<u64>,
    #[serde(default)]
    link: Settings,
    #[serde(default)]
    up: Settings,
    #[serde(default)]
    down: Settings,
    #[serde(default)]
    outage: Vec<Outage>,
    #[serde(default)]
    change: Vec<ChangeFile>,
}

/// A change of the impairments during a run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Change {
    /// When it starts, seconds after the relay started.
    pub at_s: f64,
    /// How long the ramp from the impairments in force to these takes, s (0: a step).
    pub ramp_s: f64,
    /// The impairments reached, up and down.
    pub to: [Impairment; 2],
}

/// A validated profile.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Profile {
    /// What the profile says it is.
    pub description: String,
    /// Its seed, if it names one.
    pub seed: Option<u64>,
    /// The impairments at the start: up, down.
    pub start: [Impairment; 2],
    /// Scheduled outages, by start time.
    pub outages: Vec<Outage>,
    /// Changes, by start time.
    pub changes: Vec<Change>,
}

impl Default for Profile {
    fn default() -> Self {
        Self {
            description: "a perfect link".into(),
            seed: None,
            start: [Impairment::default(), Impairment::default()],
            outages: Vec::new(),
            changes: Vec::new(),
        }
    }
}

impl Profile {
    /// Reads and checks a profile file.
    pub fn from_file(path: &Path) -> Result<Self, ProfileError> {
        let text = std::fs::read_to_string(path).map_err(|source| ProfileError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml(&text, &path.display().to_string())
    }

    /// A shipped preset by name.
    pub fn preset(name: &str) -> Result<Self, ProfileError> {
        let (_, text) = PRESETS
            .iter()
            .find(|(n, _)| *n == name)
            .ok_or_else(|| ProfileError::NoPreset(name.to_owned()))?;
        Self::from_toml(text, &format!("preset {name}"))
    }

    /// Parses and checks TOML text; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Self, ProfileError> {
        let file: ProfileFile = toml::from_str(text).map_err(|e| ProfileError::Parse {
            origin: origin.to_owned(),
            message: e.to_string(),
        })?;
        let mut start = [Impairment::default(), Impairment::default()];
        for (d, side) in [(0, &file.up), (1, &file.down)] {
            file.link.apply_to(&mut start[d]);
            side.apply_to(&mut start[d]);
        }
        let mut profile = Profile {
            description: file.description.unwrap_or_default(),
            seed: file.seed,
            start,
            outages: file.outage,
            changes: Vec::new(),
        };
        let mut changes = file.change;
        changes.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        let mut prev = profile.start.clone();
        for c in changes {
            let mut to = prev.clone();
            for (d, side) in [(0, &c.up), (1, &c.down)] {
                c.link.apply_to(&mut to[d]);
                side.apply_to(&mut to[d]);
            }
            prev = to.clone();
            profile.changes.push(Change {
                at_s: c.at_s,
                ramp_s: c.ramp_s,
                to,
            });
        }
        profile.outages.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
        profile.validate()?;
        Ok(profile)
    }

    /// Checks every value; the error names the first bad field.
    pub fn validate(&self) -> Result<(), ProfileError> {
        for (d, imp) in self.start.iter().enumerate() {
            validate_impairment(imp, DIRECTION_NAMES[d])?;
        }
        let within = |v: f64| v.is_finite() && (0.0..=MAX_SCHEDULE_S).contains(&v);
        for (i, o) in self.outages.iter().enumerate() {
            let f = |name: &str| format!("outage[{i}].{name}");
            check(&f("at_s"), o.at_s, within(o.at_s), "seconds in [0, 1e7]")?;
            check(
                &f("for_s"),
                o.for_s,
                within(o.for_s) && o.for_s > 0.0,
                "seconds in (0, 1e7]",
            )?;
        }
        for (i, c) in self.changes.iter().enumerate() {
            let f = |name: &str| format!("change[{i}].{name}");
            check(&f("at_s"), c.at_s, within(c.at_s), "seconds in [0, 1e7]")?;
            check(
                &f("ramp_s"),
                c.ramp_s,
                within(c.ramp_s),
                "seconds in [0, 1e7]",
            )?;
            for (d, imp) in c.to.iter().enumerate() {
                validate_impairment(imp, &f(DIRECTION_NAMES[d]))?;
            }
        }
        Ok(())
    }
}

/// The latest a schedule entry may start, and the longest it may last, s (about 116 days):
/// anything more is a typo, and the relay's clock arithmetic stays exact.
pub const MAX_SCHEDULE_S: f64 = 1e7;

/// The lowest rate limit accepted, Mbit/s (1 kbit/s; 0 is no limit): below it a single chunk
/// would be due in centuries.
pub const MIN_RATE_MBIT_S: f64 = 1e-3;

/// The directions' names, by index.
pub const DIRECTION_NAMES: [&str; 2] = ["up", "down"];

fn check(field: &str, value: f64, ok: bool, rule: &'static str) -> Result<(), ProfileError> {
    if ok {
        Ok(())
    } else {
        // Absurd values in scientific notation (1e300 is 301 digits otherwise).
        let tiny_or_huge = value != 0.0 && !(1e-4..1e9).contains(&value.abs());
        Err(ProfileError::Invalid {
            field: field.to_owned(),
            value: if tiny_or_huge {
                format!("{value:e}")
            } else {
                value.to_string()
            },
            rule,
        })
    }
}

/// The largest delay or jitter accepted, ms (10 minutes: anything more is a typo).
const MAX_MS: f64 = 600_000.0;

/// Checks one direction's impairment; `prefix` names it in errors.
pub fn validate_impairment(imp: &Impairment, prefix: &str) -> Result<(), ProfileError> {
    let f = |name: &str| format!("{prefix}.{name}");
    let ms = |v: f64| v.is_finite() && (0.0..=MAX_MS).contains(&v);
    let prob = |v: f64| (0.0..=1.0).contains(&v);
    let corr = |v: f64| (0.0..1.0).contains(&v);
    check(
        &f("delay_ms"),
        imp.delay_ms,
        ms(imp.delay_ms),
        "milliseconds in [0, 600000]",
    )?;
    check(
        &f("jitter_ms"),
        imp.jitter_ms,
        ms(imp.jitter_ms),
        "milliseconds in [0, 600000]",
    )?;
    check(
        &f("jitter_correlation"),
        imp.jitter_correlation,
        corr(imp.jitter_correlation),
        "a correlation in [0, 1)",
    )?;
    check(
        &f("pareto_shape"),
        imp.pareto_shape,
        imp.pareto_shape > 2.0 && imp.pareto_shape <= 100.0,
        "a shape in (2, 100]",
    )?;
    check(
        &f("loss"),
        imp.loss,
        prob(imp.loss),
        "a probability in [0, 1]",
    )?;
    check(
        &f("loss_correlation"),
        imp.loss_correlation,
        corr(imp.loss_correlation),
        "a correlation in [0, 1)",
    )?;
    check(
        &f("duplicate"),
        imp.duplicate,
        prob(imp.duplicate),
        "a probability in [0, 1]",
    )?;
    check(
        &f("reorder"),
        imp.reorder,
        prob(imp.reorder),
        "a probability in [0, 1]",
    )?;
    check(
        &f("rto_ms"),
        imp.rto_ms,
        imp.rto_ms.is_finite() && (1.0..=120_000.0).contains(&imp.rto_ms),
        "milliseconds in [1, 120000]",
    )?;
    if let Some(ge) = imp.gilbert_elliott {
        let g = |name: &str| format!("{prefix}.gilbert_elliott.{name}");
        check(&g("p"), ge.p, prob(ge.p), "a probability in [0, 1]")?;
        check(
            &g("r"),
            ge.r,
            prob(ge.r) && ge.r > 0.0,
            "a probability in (0, 1] (0 would never leave the bad state)",
        )?;
        check(
            &g("bad_loss"),
            ge.bad_loss,
            prob(ge.bad_loss),
            "a probability in [0, 1]",
        )?;
        check(
            &g("good_loss"),
            ge.good_loss,
            prob(ge.good_loss),
            "a probability in [0, 1]",
        )?;
    }
    if let Some(rate) = imp.rate {
        let r = |name: &str| format!("{prefix}.rate.{name}");
        check(
            &r("mbit_s"),
            rate.mbit_s,
            rate.mbit_s == 0.0
                || (rate.mbit_s.is_finite()
                    && (MIN_RATE_MBIT_S..=100_000.0).contains(&rate.mbit_s)),
            "Mbit/s 0 (no limit) or in [0.001, 100000]",
        )?;
        check(
            &r("burst_kb"),
            rate.burst_kb,
            rate.burst_kb.is_finite() && rate.burst_kb >= 0.0,
            "kilobytes >= 0",
        )?;
        check(
            &r("queue_kb"),
            rate.queue_kb,
            rate.queue_kb.is_finite() && rate.queue_kb > 0.0,
            "kilobytes > 0",
        )?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Regressions found by the `relay_profile` and `relay_control` fuzz targets
    /// (`fuzz/regressions/`): schedules and rates the relay's clock cannot represent were
    /// accepted, then killed its timeline or reader thread.
    #[test]
    fn absurd_times_and_rates_are_refused() {
        for (text, field) in [
            ("[[outage]]\nat_s = 1e300\nfor_s = 1.0\n", "outage[0].at_s"),
            (
                "[[outage]]\nat_s = 20.01e300\nfor_s = 1.0\n",
                "outage[0].at_s",
            ),
            ("[[outage]]\nat_s = 1.0\nfor_s = 1e300\n", "outage[0].for_s"),
            (
                "[[change]]\nat_s = 1e300\nlink = { delay_ms = 5 }\n",
                "change[0].at_s",
            ),
            (
                "[[change]]\nat_s = 1\nramp_s = 1e300\nlink = { delay_ms = 5 }\n",
                "change[0].ramp_s",
            ),
            (
                "[link.rate]\nmbit_s = 1e-300\nburst_kb = 0.0\nqueue_kb = 0.001\n",
                "up.rate.mbit_s",
            ),
        ] {
            let err = Profile::from_toml(&format!("description = \"x\"\n{text}"), "t")
                .expect_err(text)
                .to_string();
            assert!(err.contains(field), "{text}: {err}");
        }
        // The bounds themselves are fine, and 0 is still "no limit".
        Profile::from_toml(
            "[[outage]]\nat_s = 1e7\nfor_s = 1e7\n[link.rate]\nmbit_s = 0.001\nqueue_kb = 1\n",
            "t",
        )
        .unwrap();
        Profile::from_toml("[link.rate]\nmbit_s = 0\nqueue_kb = 1\n", "t").unwrap();
    }

    #[test]
    fn every_preset_loads() {
        for (name, _) in PRESETS {
            let p = Profile::preset(name).unwrap_or_else(|e| panic!("{name}: {e}"));
            assert!(!p.description.is_empty(), "{name} has no description");
            assert!(p.start[0].delay_ms > 0.0, "{name}");
        }
    }

    #[test]
    fn sides_override_the_link() {
        let p = Profile::from_toml(
            "[link]\ndelay_ms = 10\nloss = 0.01\n[up]\ndelay_ms = 30\n",
            "t",
        )
        .unwrap();
        assert_eq!(p.start[0].delay_ms, 30.0);
        assert_eq!(p.start[1].delay_ms, 10.0);
        assert_eq!(p.start[0].loss, 0.01);
    }

    #[test]
    fn changes_accumulate() {
        let p = Profile::from_toml(
            "[link]\ndelay_ms = 10\n[[change]]\nat_s = 20\nlink = { jitter_ms = 5 }\n[[change]]\nat_s = 10\nramp_s = 2\nup = { delay_ms = 150 }\n",
            "t",
        )
        .unwrap();
        assert_eq!(p.changes[0].at_s, 10.0);
        assert_eq!(p.changes[0].to[0].delay_ms, 150.0);
        assert_eq!(p.changes[0].to[1].delay_ms, 10.0);
        assert_eq!(p.changes[1].to[0].delay_ms, 150.0);
        assert_eq!(p.changes[1].to[0].jitter_ms, 5.0);
    }

    #[test]
    fn errors_name_the_field() {
        let bad = |text: &str| {
            Profile::from_toml(text, "bad.toml")
                .unwrap_err()
                .to_string()
        };
        assert_eq!(
            bad("[up]\nloss = 1.5\n"),
            "up.loss = 1.5: a probability in [0, 1]"
        );
        assert!(bad("[link]\ndelay_ms = -3\n").starts_with("up.delay_ms = -3"));
        assert!(
            bad("[link]\ndelya_ms = 3\n").contains("delya_ms"),
            "{}",
            bad("[link]\ndelya_ms = 3\n")
        );
        assert!(bad("[link]\ndelay_ms = \"x\"\n").contains("delay_ms"));
        assert!(bad("[[outage]]\nat_s = 1\nfor_s = 0\n").starts_with("outage[0].for_s = 0"));
        assert!(
            bad("[link.gilbert_elliott]\np = 0.1\nr = 0\n").starts_with("up.gilbert_elliott.r = 0")
        );
        assert!(
            bad("[[change]]\nat_s = 1\nlink = { jitter_correlation = 1 }\n")
                .starts_with("change[0].up.jitter_correlation = 1")
        );
        assert!(bad("[link]\njitter_distribution = \"cauchy\"\n").contains("jitter_distribution"));
        // Negative rates and transition probabilities are errors, not "off".
        assert!(bad("[link.rate]\nmbit_s = -5\n").starts_with("up.rate.mbit_s = -5"));
        assert!(
            bad("[link.gilbert_elliott]\np = -0.1\nr = 0.5\n")
                .starts_with("up.gilbert_elliott.p = -0.1")
        );
        assert!(
            Profile::preset("moon")
                .unwrap_err()
                .to_string()
                .contains("moon")
        );
    }

    #[test]
    fn settings_parse_from_text() {
        let cur = Impairment::default();
        let mut s = Settings::default();
        s.set("delay_ms", "150", &cur).unwrap();
        s.set("rate.mbit_s", "5", &cur).unwrap();
        s.set("gilbert_elliott.p", "0.01", &cur).unwrap();
        s.set("jitter_distribution", "pareto", &cur).unwrap();
        s.set("tcp_loss_recovery", "rto", &cur).unwrap();
        let mut imp = Impairment::default();
        s.apply_to(&mut imp);
        assert_eq!(imp.delay_ms, 150.0);
        assert_eq!(imp.rate.map(|r| r.mbit_s), Some(5.0));
        assert_eq!(imp.gilbert_elliott.map(|g| g.p), Some(0.01));
        assert_eq!(imp.jitter_distribution, Distribution::Pareto);
        assert_eq!(imp.tcp_loss_recovery, TcpRecovery::Rto);
        assert!(s.set("tcp_loss_recovery", "fast", &cur).is_err());
        assert!(s.set("delay", "1", &cur).is_err());
        assert!(s.set("loss", "lots", &cur).is_err());
    }
}
