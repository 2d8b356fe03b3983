//! Sample messages shared by the integration tests.

#![allow(dead_code)]

use protocol::{
    Command, DeviceJointState, DeviceTorque, FaultReason, Heartbeat, JointCommand, JointVec,
    LinkHealth, LinkTraffic, Message, NullSpaceLaw, OperatorCommand, Setpoint, SlaveState, Spd2,
    StationRole, TeleopState,
};

/// A joint vector from a slice that is known to fit.
pub fn jv(values: &[f64]) -> JointVec {
    JointVec::from_slice(values).expect("sample joint vector fits")
}

pub fn setpoint() -> Setpoint {
    Setpoint {
        seq: 1,
        sent_ns: 1_700_000_000_000_000_000,
        position_m: [0.3, -0.125],
        velocity_mps: [0.0, 0.05],
        engaged: true,
        clutch: false,
        master_state: TeleopState::Enabled,
        session: 0x5eed_0001,
    }
}

pub fn slave_state() -> SlaveState {
    SlaveState {
        seq: 42,
        sent_ns: 1_700_000_000_000_500_000,
        q_rad: jv(&[0.5, -0.25]),
        qd_radps: jv(&[0.0, 1.0]),
        ee_position_m: [0.3, 0.1],
        manipulability: Spd2::new(0.04, 0.01, 0.09).expect("SPD sample"),
        state: TeleopState::Enabled,
        last_applied_setpoint_seq: 41,
        fault: None,
        session: 0x51a7e,
        master_session: 0x5eed_0001,
    }
}

pub fn slave_state_hold() -> SlaveState {
    SlaveState {
        seq: 300,
        sent_ns: 5,
        q_rad: JointVec::new(),
        qd_radps: JointVec::new(),
        ee_position_m: [-1.5, 2.0],
        manipulability: Spd2::IDENTITY,
        state: TeleopState::Hold,
        last_applied_setpoint_seq: 0,
        fault: Some(FaultReason::StaleSetpoint),
        session: u64::MAX,
        master_session: 0,
    }
}

pub fn heartbeat_master() -> Heartbeat {
    Heartbeat {
        role: StationRole::Master,
        seq: 7,
        sent_ns: 1_700_000_000_000_000_000,
        state: TeleopState::Aligning,
        fault: None,
    }
}

pub fn heartbeat_slave_fault() -> Heartbeat {
    Heartbeat {
        role: StationRole::Slave,
        seq: 128,
        sent_ns: 0,
        state: TeleopState::Fault,
        fault: Some(FaultReason::TrackingError),
    }
}

pub fn device_joint_state() -> DeviceJointState {
    DeviceJointState {
        seq: 1000,
        sent_ns: 1_700_000_000_123_456_789,
        q_rad: jv(&[0.25, 0.5, -0.75, 1.0]),
        qd_radps: jv(&[0.0, 0.0, 0.125, -0.125]),
    }
}

pub fn device_torque() -> DeviceTorque {
    DeviceTorque {
        seq: 1001,
        sent_ns: 1_700_000_000_124_456_789,
        tau_nm: jv(&[0.5, -0.5, 0.0, 2.0]),
        enabled: false,
    }
}

/// A slave on a noisy host: the 20 ms HOLD budget lengthened to 49 ms (at
/// most 100 ms) after its own loop stalled up to 31.2 ms and the master's
/// sends came up to 27 ms apart.
pub fn link_health_noisy() -> LinkHealth {
    LinkHealth {
        role: StationRole::Slave,
        seq: 12,
        sent_ns: 1_700_000_000_000_000_000,
        budget_configured_us: 20_000,
        budget_effective_us: 49_000,
        budget_max_us: 100_000,
        own_stall_max_us: 31_200,
        peer_stall_max_us: 27_000,
        too_noisy: true,
        hold_entries: 3,
        hold_entries_without_link_fault: 2,
        gaps_coasted: 41,
    }
}

/// A master's view of a lossy link: 120000 slave states since start with 12
/// missing, and in the last window 100 round trips (median 0.85 ms, largest
/// 2.4 ms) and a slave state up to 1.3 ms later than the fastest; no playout
/// buffer (a master has none).
pub fn link_traffic_master() -> LinkTraffic {
    LinkTraffic {
        role: StationRole::Master,
        seq: 12,
        sent_ns: 1_700_000_000_000_000_000,
        rx: 120_000,
        seq_gaps: 12,
        rtt_samples: 100,
        rtt_p50_us: 850,
        rtt_max_us: 2_400,
        delivery_excess_max_us: 1_300,
        playout_us: 0,
    }
}

/// A slave tracking with a three-joint arm.
pub fn joint_command() -> JointCommand {
    JointCommand {
        seq: 2002,
        sent_ns: 1_700_000_000_125_456_789,
        q_rad: jv(&[0.5, -0.25, 1.5]),
        qd_radps: jv(&[0.0, 0.125, -2.0]),
        enabled: true,
    }
}

/// The first command of a slave that has no joint state yet: hold, no joints.
pub fn joint_command_hold() -> JointCommand {
    JointCommand {
        seq: 1,
        sent_ns: 5,
        q_rad: JointVec::new(),
        qd_radps: JointVec::new(),
        enabled: false,
    }
}

/// `c`, command 3 of a console session.
pub fn cmd(c: OperatorCommand) -> Message {
    Command::new(0xc0de, 3, 1_700_000_000_000_000_000, c).into()
}

/// One named sample of every message kind (and every operator command).
pub fn samples() -> Vec<(&'static str, Message)> {
    vec![
        ("setpoint", setpoint().into()),
        ("slave_state", slave_state().into()),
        ("slave_state_hold", slave_state_hold().into()),
        ("heartbeat_master", heartbeat_master().into()),
        ("heartbeat_slave_fault", heartbeat_slave_fault().into()),
        ("cmd_engage", cmd(OperatorCommand::Engage)),
        ("cmd_disengage", cmd(OperatorCommand::Disengage)),
        ("cmd_clutch_press", cmd(OperatorCommand::ClutchPress)),
        ("cmd_clutch_release", cmd(OperatorCommand::ClutchRelease)),
        ("cmd_reset_fault", cmd(OperatorCommand::ResetFault)),
        (
            "cmd_mode_tmi",
            cmd(OperatorCommand::SetNullSpaceLaw(NullSpaceLaw::Tmi)),
        ),
        (
            "cmd_mode_yoshikawa",
            cmd(OperatorCommand::SetNullSpaceLaw(NullSpaceLaw::Yoshikawa)),
        ),
        (
            "cmd_law_none",
            cmd(OperatorCommand::SetNullSpaceLaw(NullSpaceLaw::None)),
        ),
        ("device_joint_state", device_joint_state().into()),
        ("device_torque", device_torque().into()),
        ("link_health_noisy", link_health_noisy().into()),
        ("joint_command", joint_command().into()),
        ("joint_command_hold", joint_command_hold().into()),
        ("link_traffic_master", link_traffic_master().into()),
    ]
}
