//! Both control cores in one process, on simulated devices, with a perfect link: the master's
//! setpoint reaches the slave on the same tick and the slave's state reaches the master on the
//! next. What the stations do over Zenoh, without the network: for tests, benchmarks and the
//! offline simulator. [`LoopbackPair::step`] never allocates.

use control::nalgebra::{SVector, Vector2};
use control::{JointPd, OperatorGains, PacedOperator, Path, Registration};
use protocol::NullSpaceLaw;
use protocol::SlaveState;

use crate::device::{SimDeviceError, SimMasterDevice, SimSlaveRobot};
use crate::link::LinkRuleSettings;
use crate::machine::{TeleopConfig, TeleopConfigError};
use crate::master::{MasterCore, MasterInput, MasterParams, MasterStep};
use crate::slave::{SlaveCore, SlaveInput, SlaveOutput, SlaveParams};

/// The stations' default start of the slave's end-effector, m.
pub const SLAVE_START_M: [f64; 2] = [0.48, -0.35];

/// The pair could not be built.
#[derive(Debug, thiserror::Error)]
pub enum PairError {
    /// The simulated master cannot reach the path start.
    #[error(transparent)]
    Device(#[from] SimDeviceError),
    /// The slave cannot reach its start.
    #[error("the slave start: {0}")]
    SlaveStart(#[from] control::IkError),
    /// Bad tolerances or budget.
    #[error(transparent)]
    Config(#[from] TeleopConfigError),
}

/// The master station's defaults at `rate_hz`, with null-space law `law`.
#[must_use]
pub fn master_params(rate_hz: u32, law: NullSpaceLaw) -> MasterParams {
    MasterParams {
        rate_hz,
        watchdog_budget_ms: 20.0,
        link_rule: LinkRuleSettings::default(),
        teleop: TeleopConfig::default(),
        auto_engage: true,
        registration: Registration::identity(),
        law,
    }
}

/// The slave station's defaults at `rate_hz`.
#[must_use]
pub fn slave_params(rate_hz: u32) -> SlaveParams {
    SlaveParams {
        rate_hz,
        watchdog_budget_ms: 20.0,
        link_rule: LinkRuleSettings::default(),
        teleop: TeleopConfig::default(),
        align_speed_mps: 0.05,
        me_penalty_kp: control::master::DEFAULT_PENALTY_KP,
    }
}

/// The paper's redundant master on `path` under the simulated operator (the stations'
/// defaults: 60 N/m, 6 N s/m, 2 cm/s, back and forth; two RK4 substeps).
pub fn paper_master(params: &MasterParams, path: Path) -> Result<MasterCore<4>, PairError> {
    let operator = PacedOperator::new(path, OperatorGains::paper());
    let device = SimMasterDevice::new(
        control::paper::master(),
        SVector::from(control::paper::MASTER_Q0),
        operator,
        params.registration,
        2,
    )?;
    Ok(MasterCore::new(
        params,
        control::paper::master(),
        Box::new(device),
    )?)
}

/// The paper's slave at rest at `start_m` (joint PD, two RK4 substeps).
pub fn paper_slave(params: &SlaveParams, start_m: [f64; 2]) -> Result<SlaveCore, PairError> {
    let robot = control::paper::slave();
    let q0 = robot.inverse_kinematics(&Vector2::from(start_m), &SVector::from([0.0, 0.4]))?;
    let device = SimSlaveRobot::new(robot, q0, JointPd::slave_default(), 2);
    Ok(SlaveCore::new(params, robot, Box::new(device))?)
}

/// What one tick of the pair produced.
#[derive(Debug, Clone, Copy)]
pub struct PairStep {
    /// Time of the tick, s.
    pub t_s: f64,
    /// The master's step.
    pub master: MasterStep,
    /// The slave's step.
    pub slave: SlaveOutput,
}

/// Both cores on a perfect link (see the module documentation).
pub struct LoopbackPair<const N: usize> {
    /// The master.
    pub master: MasterCore<N>,
    /// The slave.
    pub slave: SlaveCore,
    dt_s: f64,
    tick: u64,
    state: Option<SlaveState>,
}

impl<const N: usize> LoopbackPair<N> {
    /// The pair at tick 0, running at `rate_hz` (the rate both cores were built for).
    #[must_use]
    pub fn new(master: MasterCore<N>, slave: SlaveCore, rate_hz: u32) -> Self {
        Self {
            master,
            slave,
            dt_s: 1.0 / f64::from(rate_hz),
            tick: 0,
            state: None,
        }
    }

    /// One tick of both cores. Never allocates.
    pub fn step(&mut self) -> PairStep {
        let t = self.tick as f64 * self.dt_s;
        let now_ns = (t * 1e9) as u64;
        self.tick += 1;
        let input = MasterInput {
            slave: self.state,
            slave_is_new: self.state.is_some(),
            slave_arrival_s: t,
            now_s: t,
            ..MasterInput::default()
        };
        let master = self.master.step(t, &input, now_ns);
        let input = SlaveInput {
            now_unix_ns: now_ns,
            ..SlaveInput::at(t, master.setpoint, true)
        };
        let slave = self.slave.step(t, &input);
        self.slave.last_applied_seq = master.setpoint.seq;
        // A perfect link and one master: the slave follows its session.
        self.slave.master_session = master.setpoint.session;
        self.state = Some(self.slave.state_message(&slave, now_ns));
        PairStep {
            t_s: t,
            master,
            slave,
        }
    }
}
