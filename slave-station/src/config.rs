//! The slave station's TOML configuration (`--station-config FILE.toml`).
//!
//! Every field has a default (the paper's setting), unknown fields are rejected, units are in
//! the names. `slave-station --print-default-config` prints this file with its defaults.

use serde::{Deserialize, Serialize};
use station_runtime::outbox::PublisherSettings;
use station_runtime::rt::{PhaseLock, PhaseLockError, RtSettings};
use teleop::link::LinkRuleSettings;
use teleop::machine::TeleopConfig;
use teleop::playout::PlayoutSettings;

/// Where the slave's joint state comes from and its joint commands go.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Robot {
    /// The simulated slave: joint PD on an RK4 plant, starting at `initial_ee_m`.
    Sim,
    /// A robot driver publishing `DeviceJointState` on `teleop/<rig>/slave/robot/joint_state`
    /// and following the `JointCommand` on `teleop/<rig>/slave/robot/command`.
    External,
}

impl Robot {
    /// Lower-case name.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Sim => "sim",
            Self::External => "external",
        }
    }
}

/// Slave station configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlaveConfig {
    /// Rig name: the `<rig>` of every key expression.
    pub rig: String,
    /// Refuse to start unless the zenoh session is the secure profile (TLS with mutual
    /// authentication, access control denying by default, scouting and gossip off): the
    /// same as `--require-secure`, which can only turn it on. See SECURITY.md.
    pub require_secure: bool,
    /// Control-loop rate, Hz (1..=20000; tested up to 4000).
    pub rate_hz: u32,
    /// Publish the slave state every this many control cycles (>= 1).
    pub state_decimation: u32,
    /// Phase-lock the control loop to the setpoints' arrival: shift the ticks until a fresh
    /// setpoint waits about this long for the tick that applies it, us (`0`: free-running, a
    /// setpoint then waits anywhere in one period, on average half of it). Capped at a quarter
    /// period (62.5 us at 4 kHz).
    pub phase_lock_wait_us: f64,
    /// Record the internal state every this many control cycles (>= 1).
    pub record_decimation: u32,
    /// Heartbeat rate, Hz.
    pub heartbeat_hz: f64,
    /// HOLD at most this long after the last valid setpoint, ms (the watchdog's budget; the
    /// timeout is the budget minus two control periods, so detection lands inside it). Gaps
    /// shorter than this are coasted: the last valid setpoint is held, without a HOLD.
    pub watchdog_budget_ms: f64,
    /// How far the HOLD budget may follow the host's measured stalls (`adaptive`, at most
    /// `budget_max_ms`); see `teleop::link`.
    pub link_rule: LinkRuleSettings,
    /// Top speed of the commanded pose while ALIGNING, m/s.
    pub align_speed_mps: f64,
    /// Initial end-effector position of the simulated slave, m (the paper's start point).
    pub initial_ee_m: [f64; 2],
    /// The simulated slave or an external robot driver over Zenoh.
    pub robot: Robot,
    /// RK4 substeps of the simulated plant per control cycle.
    pub plant_substeps: u32,
    /// Joint-limit penalty gain `k_p` of the published (penalised) ellipsoid.
    pub me_penalty_kp: f64,
    /// Joint PD gains: proportional, N m/rad.
    pub pd_kp_nm_per_rad: [f64; 2],
    /// Joint PD gains: derivative, N m s/rad.
    pub pd_kd_nms_per_rad: [f64; 2],
    /// State-machine tolerances.
    pub teleop: TeleopConfig,
    /// The setpoints' playout (jitter) buffer: `max_ms = 0` turns it off; see
    /// `teleop::playout`.
    pub playout: PlayoutSettings,
    /// Real-time settings of the control thread.
    pub rt: RtSettings,
    /// Publisher thread: `spin_us = 0` parks between frames (the default); `spin_us > 0`
    /// spins at most that long per control period around the next expected frame, which
    /// saves the wake-up of a parked thread and costs up to `spin_us / period` of one core.
    /// `cpus = "control"` (the default) runs it where `[rt] cpus` pins the control thread,
    /// `"inherit"` leaves it unpinned, a list such as `[1]` pins it there.
    pub publisher: PublisherSettings,
}

impl Default for SlaveConfig {
    fn default() -> Self {
        let pd = control::JointPd::<2>::slave_default();
        Self {
            rig: protocol::keys::DEFAULT_RIG.to_owned(),
            require_secure: false,
            rate_hz: 1000,
            state_decimation: 1,
            phase_lock_wait_us: 150.0,
            record_decimation: 1,
            heartbeat_hz: 10.0,
            watchdog_budget_ms: 20.0,
            link_rule: LinkRuleSettings::default(),
            align_speed_mps: 0.05,
            initial_ee_m: [0.48, -0.35],
            robot: Robot::Sim,
            plant_substeps: 2,
            me_penalty_kp: control::master::DEFAULT_PENALTY_KP,
            pd_kp_nm_per_rad: [pd.kp[0], pd.kp[1]],
            pd_kd_nms_per_rad: [pd.kd[0], pd.kd[1]],
            teleop: TeleopConfig::default(),
            playout: PlayoutSettings::default(),
            rt: RtSettings::default(),
            publisher: PublisherSettings::default(),
        }
    }
}

pub use station_runtime::station::ConfigError;
use station_runtime::station::{
    StationConfig, positive, validate_rig_and_rate, validate_shared_settings,
};

impl StationConfig for SlaveConfig {
    fn rig_and_rate(&mut self) -> (&mut String, &mut u32) {
        (&mut self.rig, &mut self.rate_hz)
    }

    fn validate(&self) -> Result<(), ConfigError> {
        validate_rig_and_rate(&self.rig, self.rate_hz)?;
        if self.state_decimation == 0 || self.record_decimation == 0 {
            return Err(ConfigError {
                field: "state_decimation/record_decimation",
                why: "must be >= 1".into(),
            });
        }
        positive("heartbeat_hz", self.heartbeat_hz)?;
        positive("watchdog_budget_ms", self.watchdog_budget_ms)?;
        positive("align_speed_mps", self.align_speed_mps)?;
        positive("me_penalty_kp", self.me_penalty_kp)?;
        for v in self.pd_kp_nm_per_rad.iter().chain(&self.pd_kd_nms_per_rad) {
            positive("pd gains", *v)?;
        }
        if !(self.phase_lock_wait_us.is_finite() && self.phase_lock_wait_us >= 0.0) {
            return Err(ConfigError {
                field: "phase_lock_wait_us",
                why: format!("must be finite and >= 0, got {}", self.phase_lock_wait_us),
            });
        }
        if let Err(e) = self.phase_lock() {
            return Err(ConfigError {
                field: "phase_lock_wait_us",
                why: e.to_string(),
            });
        }
        if let Err(why) = self.playout.validate() {
            return Err(ConfigError {
                field: "playout",
                why,
            });
        }
        if !self.initial_ee_m.iter().all(|v| v.is_finite()) {
            return Err(ConfigError {
                field: "initial_ee_m",
                why: "must be finite".into(),
            });
        }
        validate_shared_settings(&station_runtime::shared_settings!(self))
    }
}

impl SlaveConfig {
    /// What the control core needs of this configuration.
    #[must_use]
    pub fn core_params(&self) -> teleop::slave::SlaveParams {
        teleop::slave::SlaveParams {
            rate_hz: self.rate_hz,
            watchdog_budget_ms: self.watchdog_budget_ms,
            link_rule: self.link_rule,
            teleop: self.teleop,
            align_speed_mps: self.align_speed_mps,
            me_penalty_kp: self.me_penalty_kp,
        }
    }

    /// The joint PD of the simulated slave.
    #[must_use]
    pub fn pd(&self) -> control::JointPd<2> {
        control::JointPd {
            kp: control::nalgebra::SVector::from(self.pd_kp_nm_per_rad),
            kd: control::nalgebra::SVector::from(self.pd_kd_nms_per_rad),
        }
    }

    /// The phase lock of the control loop, `None` when `phase_lock_wait_us` is 0.
    pub fn phase_lock(&self) -> Result<Option<PhaseLock>, PhaseLockError> {
        if self.phase_lock_wait_us <= 0.0 || self.rate_hz == 0 {
            return Ok(None);
        }
        let period_ns = 1_000_000_000 / u64::from(self.rate_hz);
        let wait_ns = ((self.phase_lock_wait_us * 1e3) as u64).min(period_ns / 4);
        PhaseLock::new(period_ns, wait_ns).map(Some)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use station_runtime::station::check_config_type;

    #[test]
    fn phase_lock_is_on_by_default_and_checked() {
        let d = SlaveConfig::default();
        assert_eq!(d.phase_lock().unwrap().unwrap().target_wait_ns(), 150_000);
        let off: SlaveConfig = toml::from_str("phase_lock_wait_us = 0").unwrap();
        assert!(off.phase_lock().unwrap().is_none());
        off.validate().unwrap();
        for bad in [
            "phase_lock_wait_us = -1",
            "phase_lock_wait_us = nan",
            "phase_lock_wait_us = inf",
        ] {
            let c: SlaveConfig = toml::from_str(bad).unwrap();
            let e = c.validate().unwrap_err();
            assert_eq!(e.field, "phase_lock_wait_us", "{bad}: {e}");
        }
        // Capped at a quarter period: 250 us at 1 kHz, 62.5 us at 4 kHz.
        let long: SlaveConfig = toml::from_str("phase_lock_wait_us = 600").unwrap();
        long.validate().unwrap();
        assert_eq!(
            long.phase_lock().unwrap().unwrap().target_wait_ns(),
            250_000
        );
        let fast: SlaveConfig = toml::from_str("rate_hz = 4000").unwrap();
        fast.validate().unwrap();
        assert_eq!(fast.phase_lock().unwrap().unwrap().target_wait_ns(), 62_500);
    }

    #[test]
    fn typos_and_bad_values_are_rejected() {
        for typo in ["rate_hertz = 100", "[teleop]\nalign_tol = 1.0"] {
            assert!(toml::from_str::<SlaveConfig>(typo).is_err(), "{typo}");
        }
        for bad in ["rig = \"a/b\"", "watchdog_budget_ms = 1.0"] {
            let c: SlaveConfig = toml::from_str(bad).unwrap();
            assert!(c.validate().is_err(), "{bad}");
        }
    }

    #[test]
    fn default_example_and_publisher_section_check() {
        let example = include_str!("../slave.example.toml");
        check_config_type::<SlaveConfig>(example).unwrap();
    }
}
