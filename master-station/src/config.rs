//! The master station's TOML configuration (`--station-config FILE.toml`).
//!
//! Every field has a default (the paper's setting), unknown fields are rejected, units are in
//! the names. `master-station --print-default-config` prints it.

use serde::{Deserialize, Serialize};
use station_runtime::outbox::PublisherSettings;
use station_runtime::rt::RtSettings;
use teleop::link::LinkRuleSettings;
use teleop::machine::TeleopConfig;

/// Which master and which null-space law (`--controller`): the redundant master with the TMI
/// or the Yoshikawa law, or the 2-DoF "Rehab" master (whose law is
/// [`protocol::NullSpaceLaw::None`]: it has no null space).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Redundant 4-DoF master, null space minimises the TMI (the paper's proposal).
    Tmi,
    /// Redundant 4-DoF master, null space maximises its own Yoshikawa index.
    Yoshikawa,
    /// The 2-DoF "Rehab" master (last two joints locked), no null space.
    Rehab,
}

impl Mode {
    /// Lower-case name.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Tmi => "tmi",
            Self::Yoshikawa => "yoshikawa",
            Self::Rehab => "rehab",
        }
    }
}

/// Where the master's joint state comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Device {
    /// The simulated master robot driven by the simulated operator.
    Sim,
    /// A device driver publishing `DeviceJointState` and applying `DeviceTorque` over Zenoh.
    External,
}

/// Master-to-task registration: `x_task = scale * R(rotation) * x_master + offset`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RegistrationConfig {
    /// Rotation of the master frame in the task frame, rad.
    pub rotation_rad: f64,
    /// Motion scale, task metres per master metre.
    pub motion_scale: f64,
    /// Task-frame position of the master frame's origin, m.
    pub offset_m: [f64; 2],
}

impl Default for RegistrationConfig {
    fn default() -> Self {
        Self {
            rotation_rad: 0.0,
            motion_scale: 1.0,
            offset_m: [0.0, 0.0],
        }
    }
}

/// The simulated operator: a PD pulling the hand towards a reference that moves along the path
/// (in the task frame) at constant speed, back and forth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OperatorConfig {
    /// Stiffness of the operator's hand, N/m.
    pub kp_n_per_m: f64,
    /// Damping of the operator's hand, N s/m.
    pub kd_ns_per_m: f64,
    /// Reference speed along the path, m/s (the paper: 2 cm/s).
    pub speed_mps: f64,
    /// A CSV of `x,y` task-frame points in metres; empty: the paper's W path.
    pub path_csv: String,
}

impl Default for OperatorConfig {
    fn default() -> Self {
        Self {
            kp_n_per_m: 60.0,
            kd_ns_per_m: 6.0,
            speed_mps: 0.02,
            path_csv: String::new(),
        }
    }
}

/// Master station configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MasterConfig {
    /// Rig name: the `<rig>` of every key expression.
    pub rig: String,
    /// Refuse to start unless the zenoh session is the secure profile (TLS with mutual
    /// authentication, access control denying by default, scouting and gossip off): the
    /// same as `--require-secure`, which can only turn it on. See SECURITY.md.
    pub require_secure: bool,
    /// Control-loop rate, Hz.
    pub rate_hz: u32,
    /// Heartbeat rate, Hz.
    pub heartbeat_hz: f64,
    /// Leave ENABLED for HOLD at most this long after the last slave state, ms.
    pub watchdog_budget_ms: f64,
    /// How far the HOLD budget may follow the host's measured stalls (`adaptive`, at most
    /// `budget_max_ms`); gaps shorter than the budget are coasted. See
    /// `teleop::link`.
    pub link_rule: LinkRuleSettings,
    /// Master model and null-space law.
    pub mode: Mode,
    /// Simulated or external master device.
    pub device: Device,
    /// Engage at start (otherwise wait for an `Engage` operator command).
    pub auto_engage: bool,
    /// Record the internal state every this many control cycles (>= 1).
    pub record_decimation: u32,
    /// RK4 substeps of the simulated master per control cycle.
    pub plant_substeps: u32,
    /// Registration of the master into the task frame.
    pub registration: RegistrationConfig,
    /// The simulated operator.
    pub operator: OperatorConfig,
    /// State-machine tolerances.
    pub teleop: TeleopConfig,
    /// Real-time settings of the control thread.
    pub rt: RtSettings,
    /// Publisher thread: `spin_us = 0` parks between frames (the default); `spin_us > 0`
    /// spins at most that long per control period around the next expected frame, which
    /// saves the wake-up of a parked thread and costs up to `spin_us / period` of one core.
    /// `cpus = "control"` (the default) runs it where `[rt] cpus` pins the control thread,
    /// `"inherit"` leaves it unpinned, a list such as `[1]` pins it there.
    pub publisher: PublisherSettings,
}

impl Default for MasterConfig {
    fn default() -> Self {
        Self {
            rig: protocol::keys::DEFAULT_RIG.to_owned(),
            require_secure: false,
            rate_hz: 1000,
            heartbeat_hz: 10.0,
            watchdog_budget_ms: 20.0,
            link_rule: LinkRuleSettings::default(),
            mode: Mode::Tmi,
            device: Device::Sim,
            auto_engage: true,
            record_decimation: 1,
            plant_substeps: 2,
            registration: RegistrationConfig::default(),
            operator: OperatorConfig::default(),
            teleop: TeleopConfig::default(),
            rt: RtSettings::default(),
            publisher: PublisherSettings::default(),
        }
    }
}

pub use station_runtime::station::ConfigError;
use station_runtime::station::{
    StationConfig, positive, validate_rig_and_rate, validate_shared_settings,
};

impl MasterConfig {
    /// The simulated operator along the configured path (the W path by default); `None`
    /// with an external device.
    pub fn operator(&self) -> anyhow::Result<Option<control::PacedOperator>> {
        use anyhow::Context as _;
        if self.device == Device::External {
            return Ok(None);
        }
        let file = &self.operator.path_csv;
        let path = if file.is_empty() {
            control::Path::w_path()
        } else {
            std::fs::read_to_string(file)
                .map_err(anyhow::Error::from)
                .and_then(|text| Ok(control::Path::from_csv_str(&text, file)?))
                .with_context(|| format!("loading the operator path {file}"))?
        };
        let o = &self.operator;
        let gains = control::OperatorGains {
            kp_n_per_m: o.kp_n_per_m,
            kd_ns_per_m: o.kd_ns_per_m,
            speed_mps: o.speed_mps,
        };
        Ok(Some(control::PacedOperator::new(path, gains)))
    }

    /// The registration as the control crate's type.
    #[must_use]
    pub fn registration(&self) -> control::Registration {
        let r = &self.registration;
        control::Registration::new(r.rotation_rad, r.motion_scale, r.offset_m)
    }

    /// What the control core needs of this configuration.
    #[must_use]
    pub fn core_params(&self) -> teleop::master::MasterParams {
        teleop::master::MasterParams {
            rate_hz: self.rate_hz,
            watchdog_budget_ms: self.watchdog_budget_ms,
            link_rule: self.link_rule,
            teleop: self.teleop,
            auto_engage: self.auto_engage,
            registration: self.registration(),
            law: match self.mode {
                Mode::Tmi => protocol::NullSpaceLaw::Tmi,
                Mode::Yoshikawa => protocol::NullSpaceLaw::Yoshikawa,
                // "rehab" is a robot, not a law: the 2-DoF master has no null space.
                Mode::Rehab => protocol::NullSpaceLaw::None,
            },
        }
    }
}

impl StationConfig for MasterConfig {
    fn rig_and_rate(&mut self) -> (&mut String, &mut u32) {
        (&mut self.rig, &mut self.rate_hz)
    }

    fn validate(&self) -> Result<(), ConfigError> {
        validate_rig_and_rate(&self.rig, self.rate_hz)?;
        if self.record_decimation == 0 {
            return Err(ConfigError {
                field: "record_decimation",
                why: "must be >= 1".into(),
            });
        }
        positive("heartbeat_hz", self.heartbeat_hz)?;
        positive("watchdog_budget_ms", self.watchdog_budget_ms)?;
        positive("registration.motion_scale", self.registration.motion_scale)?;
        positive("operator.kp_n_per_m", self.operator.kp_n_per_m)?;
        positive("operator.kd_ns_per_m", self.operator.kd_ns_per_m)?;
        positive("operator.speed_mps", self.operator.speed_mps)?;
        let r = &self.registration;
        if !(r.rotation_rad.is_finite() && r.offset_m.iter().all(|v| v.is_finite())) {
            return Err(ConfigError {
                field: "registration",
                why: "rotation and offset must be finite".into(),
            });
        }
        validate_shared_settings(&station_runtime::shared_settings!(self))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use station_runtime::station::check_config_type;

    #[test]
    fn typos_and_bad_values_are_rejected() {
        assert!(toml::from_str::<MasterConfig>("mode = \"tmi2\"").is_err());
        assert!(toml::from_str::<MasterConfig>("[operator]\nspeed = 1.0").is_err());
        let c: MasterConfig = toml::from_str("[registration]\nmotion_scale = 0.0").unwrap();
        assert!(c.validate().is_err());
        let c: MasterConfig = toml::from_str("rig = \"\"").unwrap();
        assert!(c.validate().is_err());
    }

    #[test]
    fn default_example_and_publisher_section_check() {
        let example = include_str!("../master.example.toml");
        check_config_type::<MasterConfig>(example).unwrap();
    }
}
