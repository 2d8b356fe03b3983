//! The device seams: what the control cores need of the hardware they drive.
//!
//! - [`MasterDevice`]: the master's device, the thing the operator holds. It reports its joints
//!   and takes joint torques. [`SimMasterDevice`] is the simulated master robot under the
//!   simulated operator's hand. An external device (a driver over Zenoh) implements the same
//!   trait in `station-runtime`.
//! - [`SlaveRobot`]: the slave's robot. It reports its joints and takes a joint position and
//!   rate target (a position-controlled arm, as surgical arms are driven). [`SimSlaveRobot`] is
//!   the simulated slave (joint PD on an RK4 plant). An external robot driver over Zenoh
//!   implements it in `station-runtime`.
//!
//! A device on the far side of a link watches that link with its own
//! [`LinkMonitor`](crate::link::LinkMonitor) and reports the check on every tick; the core
//! treats a stale device like a stale peer (HOLD), and a coasting one sends zero velocity.
//!
//! The control thread calls these once per tick: implementations never allocate, block or do
//! I/O there (an external device only hands data over through lock-free buffers).

use control::nalgebra::{SVector, Vector2};
use control::{JointPd, PacedOperator, PlanarRobot, Registration, TorquePlant};

use crate::link::{LinkCheck, LinkMonitor};
use protocol::TeleopState;

/// Joint positions (rad) and rates (rad/s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Joints<const N: usize> {
    /// Positions, rad.
    pub q: SVector<f64, N>,
    /// Rates, rad/s.
    pub qd: SVector<f64, N>,
}

impl<const N: usize> From<&TorquePlant<N>> for Joints<N> {
    fn from(plant: &TorquePlant<N>) -> Self {
        Self {
            q: plant.state.q,
            qd: plant.state.qd,
        }
    }
}

impl<const N: usize> Joints<N> {
    /// At `q`, at rest.
    #[must_use]
    pub fn at_rest(q: SVector<f64, N>) -> Self {
        Self {
            q,
            qd: SVector::zeros(),
        }
    }
}

/// What a device reported at the start of a tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sensed {
    /// The device's link, for a device on the far side of one (`None`: simulated, always
    /// fresh).
    pub link: Option<LinkCheck>,
    /// The newest reading was unusable (for example the wrong number of joints).
    pub bad_reading: bool,
}

/// One period of the master's torques, and what the device needs to know around them.
#[derive(Debug, Clone, Copy)]
pub struct MasterActuation<const N: usize> {
    /// Joint torques, N m.
    pub tau: SVector<f64, N>,
    /// The master's state after this tick's step: a device applies torques only while it
    /// [`is_moving`](TeleopState::is_moving).
    pub state: TeleopState,
    /// End-effector position and velocity, master frame.
    pub ee: Vector2<f64>,
    /// End-effector velocity, master frame, m/s.
    pub ee_velocity: Vector2<f64>,
    /// Control period, s.
    pub dt_s: f64,
    /// Now, ns since the UNIX epoch (the stamp of anything sent).
    pub now_unix_ns: u64,
}

/// What the master's device did with one period of torques.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MasterActuated {
    /// The hand force on the master, master frame, N (zero when unknown).
    pub hand_force: Vector2<f64>,
    /// The operator's reference, task frame, m, when the device knows it (simulated).
    pub reference: Option<Vector2<f64>>,
    /// The device could not apply them (a simulated plant that diverged).
    pub failed: bool,
}

/// The master's device: the thing the operator holds.
pub trait MasterDevice<const N: usize>: Send {
    /// Takes in what arrived since the previous tick (`now_s`: monotonic s); a simulated
    /// device has nothing to take in.
    fn sense(&mut self, _now_s: f64) -> Sensed {
        Sensed::default()
    }
    /// The joints as last measured.
    fn joints(&self) -> Joints<N>;
    /// One period of torques.
    fn actuate(&mut self, act: &MasterActuation<N>) -> MasterActuated;
    /// The monitor of the device's link, for a device on the far side of one.
    fn link(&self) -> Option<&LinkMonitor> {
        None
    }
    /// Distance the simulated operator's reference travelled, m (0 for a real hand).
    fn travelled_m(&self) -> f64 {
        0.0
    }
    /// The device's name in summaries: `sim` or `external`.
    fn kind(&self) -> &'static str;
}

/// The simulated master: the robot as an RK4 plant under the simulated operator's hand.
pub struct SimMasterDevice<const N: usize> {
    plant: TorquePlant<N>,
    operator: PacedOperator,
    registration: Registration,
}

/// The simulated master could not start.
#[derive(Debug, thiserror::Error)]
pub enum SimDeviceError {
    /// The start pose is outside the robot's workspace.
    #[error("the start ({x:.3}, {y:.3}) m is not reachable: {source}")]
    Unreachable {
        /// Task-frame x.
        x: f64,
        /// Task-frame y.
        y: f64,
        /// IK's explanation.
        source: control::IkError,
    },
}

impl<const N: usize> SimMasterDevice<N> {
    /// The master at rest with its end-effector on the operator's path start (IK from `seed`).
    pub fn new(
        robot: PlanarRobot<N>,
        seed: SVector<f64, N>,
        operator: PacedOperator,
        registration: Registration,
        plant_substeps: usize,
    ) -> Result<Self, SimDeviceError> {
        let start = operator.path().start();
        let target = registration.point_to_master(&start);
        let q0 = robot.inverse_kinematics(&target, &seed).map_err(|source| {
            SimDeviceError::Unreachable {
                x: start.x,
                y: start.y,
                source,
            }
        })?;
        Ok(Self {
            plant: TorquePlant::new(robot, q0, plant_substeps),
            operator,
            registration,
        })
    }
}

impl<const N: usize> MasterDevice<N> for SimMasterDevice<N> {
    fn joints(&self) -> Joints<N> {
        Joints::from(&self.plant)
    }

    fn actuate(&mut self, act: &MasterActuation<N>) -> MasterActuated {
        // The operator keeps moving the master while the clutch is pressed (that is what a
        // clutch is for: reposition the master, the slave stays).
        let moving = act.state == TeleopState::Enabled;
        let (x_ref, v_ref) = self.operator.reference(moving, act.dt_s);
        let x_ref_m = self.registration.point_to_master(&x_ref);
        let v_ref_m = self.registration.vector_to_master(&v_ref);
        let f_h = self
            .operator
            .gains()
            .hand_force(&x_ref_m, &v_ref_m, &act.ee, &act.ee_velocity);
        let failed = self.plant.step(&act.tau, &f_h, act.dt_s).is_err();
        MasterActuated {
            hand_force: f_h,
            reference: Some(x_ref),
            failed,
        }
    }

    fn travelled_m(&self) -> f64 {
        self.operator.travelled_m
    }

    fn kind(&self) -> &'static str {
        "sim"
    }
}

/// One period of the slave's joint target.
#[derive(Debug, Clone, Copy)]
pub struct JointTarget<const N: usize> {
    /// Desired positions, rad.
    pub q: SVector<f64, N>,
    /// Desired rates (feed-forward), rad/s.
    pub qd: SVector<f64, N>,
    /// The slave is moving (ALIGNING or ENABLED); otherwise it holds, and `q` is where.
    pub moving: bool,
    /// Control period, s.
    pub dt_s: f64,
    /// Now, ns since the UNIX epoch (the stamp of anything sent).
    pub now_unix_ns: u64,
}

/// What the slave's robot did with one period of its target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RobotEvents {
    /// A joint hit a hard stop or a rate limit.
    pub limit_violation: bool,
    /// The robot could not follow (a simulated plant that diverged).
    pub failed: bool,
}

/// The slave's robot.
pub trait SlaveRobot<const N: usize>: Send {
    /// Takes in what arrived since the previous tick (`now_s`: monotonic s); a simulated
    /// robot has nothing to take in.
    fn sense(&mut self, _now_s: f64) -> Sensed {
        Sensed::default()
    }
    /// The joints as last measured.
    fn joints(&self) -> Joints<N>;
    /// One period towards `target`.
    fn command(&mut self, target: &JointTarget<N>) -> RobotEvents;
    /// The monitor of the robot's link, for a robot on the far side of one.
    fn link(&self) -> Option<&LinkMonitor> {
        None
    }
    /// The robot's name in summaries: `sim` or `external`.
    fn kind(&self) -> &'static str;
}

/// The simulated slave: joint PD on an RK4 plant with hard stops.
pub struct SimSlaveRobot<const N: usize> {
    plant: TorquePlant<N>,
    pd: JointPd<N>,
}

impl<const N: usize> SimSlaveRobot<N> {
    /// The robot at rest at `q0`.
    #[must_use]
    pub fn new(
        robot: PlanarRobot<N>,
        q0: SVector<f64, N>,
        pd: JointPd<N>,
        substeps: usize,
    ) -> Self {
        Self {
            plant: TorquePlant::new(robot, q0, substeps),
            pd,
        }
    }
}

impl<const N: usize> SlaveRobot<N> for SimSlaveRobot<N> {
    fn joints(&self) -> Joints<N> {
        Joints::from(&self.plant)
    }

    fn command(&mut self, target: &JointTarget<N>) -> RobotEvents {
        let s = self.plant.state;
        let tau = self.pd.torque(&s.q, &s.qd, &target.q, &target.qd);
        match self.plant.step(&tau, &Vector2::zeros(), target.dt_s) {
            Ok(ev) => RobotEvents {
                limit_violation: ev.stop_engaged || ev.velocity_clamped,
                failed: false,
            },
            Err(_) => RobotEvents {
                limit_violation: false,
                failed: true,
            },
        }
    }

    fn kind(&self) -> &'static str {
        "sim"
    }
}
