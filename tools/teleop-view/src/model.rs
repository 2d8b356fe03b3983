//! What the view knows about a rig, built from the payloads it receives, and the frame it
//! sends to the page.
//!
//! Pure: no clock, no network. Every payload comes in with its key and the time it arrived
//! (seconds since the view started); [`Model::frame`] says what the page draws at a time.
//! A payload that does not decode as the message of its key, or whose role does not match
//! its key, or that arrives on a key of no topic, is counted under its topic and reason and
//! changes nothing else.

use std::collections::{BTreeMap, VecDeque};

use control::PlanarRobot;
use control::model::paper;
use control::path::Path;
use nalgebra::SVector;
use protocol::keys::{Rig, Topic};
use protocol::{
    DecodeError, FaultReason, Heartbeat, LinkHealth, LinkTraffic, Message, Setpoint, SlaveState,
    Spd2, StationRole, TeleopState, decode,
};
use serde::Serialize;

/// Points of the slave's end-effector trace the view keeps (at most one per
/// [`TRACE_STEP_S`]): 60 s.
pub const TRACE_LEN: usize = 1500;
/// Least time between two trace points, s (the W task moves the slave about 1 mm in it).
pub const TRACE_STEP_S: f64 = 0.04;
/// Points of the scrolling plot the view keeps (one per frame at most): 30 s at 30 fps.
pub const HISTORY_LEN: usize = 900;
/// A station whose heartbeat is older than this is shown as silent, s.
pub const SILENT_AFTER_S: f64 = 1.0;

/// The static part of the scene: what the page draws once.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Scene {
    /// The rig's name.
    pub rig: String,
    /// The reference path (the W path), task frame, m.
    pub path: Vec<[f64; 2]>,
    /// The slave's link lengths, m (base first).
    pub slave_links_m: Vec<f64>,
    /// Scale of the drawn manipulability ellipses: metres drawn per (m/s)/(rad/s).
    pub ellipse_scale: f64,
    /// Bounds of the task-frame drawing, m: `[x_min, y_min, x_max, y_max]`.
    pub bounds_m: [f64; 4],
}

impl Scene {
    /// The scene of `rig` for the paper's slave and the W path.
    #[must_use]
    pub fn new(rig: &Rig) -> Self {
        let slave = paper::slave();
        let path: Vec<[f64; 2]> = Path::w_path()
            .samples(0.005)
            .iter()
            .map(|p| [p.x, p.y])
            .collect();
        let links: Vec<f64> = slave.lengths[..slave.n_links].to_vec();
        Self {
            rig: rig.as_str().to_owned(),
            path,
            slave_links_m: links,
            ellipse_scale: ELLIPSE_SCALE,
            bounds_m: BOUNDS_M,
        }
    }
}

/// What the page draws of the task frame, m: the slave's base (the origin), its elbow and the
/// W path with a margin (`[x_min, y_min, x_max, y_max]`).
const BOUNDS_M: [f64; 4] = [-0.05, -0.4, 0.75, 0.4];

/// Metres drawn per (m/s)/(rad/s) of a manipulability ellipse's axis.
const ELLIPSE_SCALE: f64 = 0.15;

/// An ellipse: centre, semi-axes and the angle of the first axis.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct Ellipse {
    /// Centre, m.
    pub center: [f64; 2],
    /// Semi-axes (major first), in the matrix's units (the square roots of its eigenvalues).
    pub axes: [f64; 2],
    /// Angle of the major axis from the x axis, rad.
    pub angle_rad: f64,
}

impl Ellipse {
    /// The ellipse `{x : x^T M^-1 x = 1}` of an SPD matrix `m`, centred at `center`.
    #[must_use]
    pub fn of(m: &Spd2, center: [f64; 2]) -> Self {
        let (a, b, c) = (m.m00(), m.m01(), m.m11());
        let mean = 0.5 * (a + c);
        let d = (0.25 * (a - c) * (a - c) + b * b).sqrt();
        let (l1, l2) = (mean + d, (mean - d).max(0.0));
        Self {
            center,
            axes: [l1.sqrt(), l2.sqrt()],
            angle_rad: 0.5 * (2.0 * b).atan2(a - c),
        }
    }
}

/// What the page shows of the slave.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SlaveView {
    /// Its joint angles, rad.
    pub q_rad: Vec<f64>,
    /// The joints' positions from the base to the end-effector, m (drawn as the arm).
    pub arm_m: Vec<[f64; 2]>,
    /// Its end-effector, m, as it reports it.
    pub ee_m: [f64; 2],
    /// Its manipulability ellipse at the end-effector.
    pub ellipse: Ellipse,
    /// Yoshikawa's index of its ellipse, `sqrt(det M)`.
    pub yoshikawa: f64,
    /// Its state.
    pub state: TeleopState,
    /// Its fault, if any.
    pub fault: Option<FaultReason>,
    /// Its sequence number.
    pub seq: u64,
    /// The master session it follows (0: none).
    pub master_session: u64,
    /// How long ago its state arrived, s.
    pub age_s: f64,
}

/// What the page shows of the newest setpoint.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct SetpointView {
    /// Commanded position, task frame, m.
    pub position_m: [f64; 2],
    /// Engaged.
    pub engaged: bool,
    /// Clutch pressed.
    pub clutch: bool,
    /// The master's state.
    pub master_state: TeleopState,
    /// Its sequence number.
    pub seq: u64,
    /// How long ago it arrived, s.
    pub age_s: f64,
}

/// One station as the page shows it.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct StationView {
    /// Its heartbeat arrived within [`SILENT_AFTER_S`].
    pub heard: bool,
    /// Its state, from its newest heartbeat.
    pub state: Option<TeleopState>,
    /// Its fault, from its newest heartbeat.
    pub fault: Option<FaultReason>,
    /// Since its newest heartbeat, s.
    pub heartbeat_age_s: Option<f64>,
    /// The round trip it measures (the master's), median of the window, ms.
    pub rtt_p50_ms: Option<f64>,
    /// The largest round trip of the window, ms.
    pub rtt_max_ms: Option<f64>,
    /// Its peer's messages it counted missing, of all it expected, since it started.
    pub loss: Option<f64>,
    /// The playout delay in force (the slave's), ms.
    pub playout_ms: Option<f64>,
    /// HOLD entries it reported.
    pub hold_entries: Option<u32>,
}

/// A point of the scrolling plot.
#[derive(Debug, Clone, Copy, Serialize, PartialEq)]
pub struct HistoryPoint {
    /// Time, s since the view started.
    pub t_s: f64,
    /// The slave's Yoshikawa index then.
    pub slave_yoshikawa: f64,
    /// The master's round trip then (median of its window), ms.
    pub rtt_ms: Option<f64>,
}

/// One frame for the page.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct Frame {
    /// Time, s since the view started.
    pub t_s: f64,
    /// The slave, once a state arrived.
    pub slave: Option<SlaveView>,
    /// The newest setpoint, once one arrived.
    pub setpoint: Option<SetpointView>,
    /// The master station.
    pub master: StationView,
    /// The slave station.
    pub slave_station: StationView,
    /// The slave's end-effector trace, oldest first, m.
    pub trace_m: Vec<[f64; 2]>,
    /// The scrolling plot, oldest first.
    pub history: Vec<HistoryPoint>,
    /// Payloads received, by topic suffix.
    pub received: BTreeMap<String, u64>,
    /// Payloads refused, by `topic: reason`.
    pub rejected: BTreeMap<String, u64>,
}

/// Why a payload changed nothing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Its key is not a topic of the rig.
    UnknownKey,
    /// It does not decode.
    Malformed(DecodeError),
    /// It decodes, as a message of another kind than its key carries.
    WrongKind,
    /// Its role field is not its key's.
    WrongRole,
}

impl Refusal {
    fn name(self) -> &'static str {
        match self {
            Refusal::UnknownKey => "unknown_key",
            Refusal::Malformed(DecodeError::UnsupportedVersion { .. }) => "wrong_version",
            Refusal::Malformed(_) => "malformed",
            Refusal::WrongKind => "wrong_kind",
            Refusal::WrongRole => "wrong_role",
        }
    }
}

/// The view's knowledge of a rig.
#[derive(Debug)]
pub struct Model {
    /// Each topic's full key on this rig, computed once.
    keys: Vec<(String, Topic)>,
    slave_robot: PlanarRobot<2>,
    slave: Option<(f64, SlaveState)>,
    setpoint: Option<(f64, Setpoint)>,
    heartbeat: [Option<(f64, Heartbeat)>; 2],
    traffic: [Option<LinkTraffic>; 2],
    health: [Option<LinkHealth>; 2],
    trace: VecDeque<[f64; 2]>,
    last_trace_s: f64,
    history: VecDeque<HistoryPoint>,
    received: BTreeMap<String, u64>,
    rejected: BTreeMap<String, u64>,
}

const fn slot(role: StationRole) -> usize {
    match role {
        StationRole::Master => 0,
        StationRole::Slave => 1,
    }
}

impl Model {
    /// Knows nothing yet of `rig`.
    #[must_use]
    pub fn new(rig: Rig) -> Self {
        Self {
            keys: Topic::ALL.iter().map(|t| (t.key(&rig), *t)).collect(),
            slave_robot: paper::slave(),
            slave: None,
            setpoint: None,
            heartbeat: [None, None],
            traffic: [None, None],
            health: [None, None],
            trace: VecDeque::with_capacity(TRACE_LEN),
            last_trace_s: f64::NEG_INFINITY,
            history: VecDeque::with_capacity(HISTORY_LEN),
            received: BTreeMap::new(),
            rejected: BTreeMap::new(),
        }
    }

    /// The topic of `key` on this rig, if any.
    fn topic(&self, key: &str) -> Option<Topic> {
        self.keys.iter().find(|(k, _)| k == key).map(|(_, t)| *t)
    }

    /// Takes a payload that arrived on `key` at `t_s`; `Err` says why it changed nothing
    /// (it is counted too).
    pub fn ingest(&mut self, key: &str, payload: &[u8], t_s: f64) -> Result<(), Refusal> {
        let topic = self.topic(key);
        let label = topic.map_or("other", Topic::suffix);
        let result = match topic {
            None => Err(Refusal::UnknownKey),
            Some(t) => self.apply(t, payload, t_s),
        };
        match result {
            Ok(()) => *self.received.entry(label.to_owned()).or_default() += 1,
            Err(r) => {
                *self
                    .rejected
                    .entry(format!("{label}: {}", r.name()))
                    .or_default() += 1
            }
        }
        result
    }

    fn apply(&mut self, topic: Topic, payload: &[u8], t_s: f64) -> Result<(), Refusal> {
        let message = decode(payload).map_err(Refusal::Malformed)?;
        match (topic, message) {
            (Topic::SlaveState, Message::SlaveState(s)) => {
                if t_s - self.last_trace_s >= TRACE_STEP_S - 1e-9 {
                    if self.trace.len() == TRACE_LEN {
                        self.trace.pop_front();
                    }
                    self.trace.push_back(s.ee_position_m);
                    self.last_trace_s = t_s;
                }
                self.slave = Some((t_s, s));
            }
            (Topic::Setpoint, Message::Setpoint(s)) => self.setpoint = Some((t_s, s)),
            (Topic::MasterHeartbeat | Topic::SlaveHeartbeat, Message::Heartbeat(h)) => {
                let want = if topic == Topic::MasterHeartbeat {
                    StationRole::Master
                } else {
                    StationRole::Slave
                };
                if h.role != want {
                    return Err(Refusal::WrongRole);
                }
                self.heartbeat[slot(h.role)] = Some((t_s, h));
            }
            (Topic::MasterLinkTraffic | Topic::SlaveLinkTraffic, Message::LinkTraffic(l)) => {
                if topic != role_topic_traffic(l.role) {
                    return Err(Refusal::WrongRole);
                }
                self.traffic[slot(l.role)] = Some(l);
            }
            (Topic::MasterLinkHealth | Topic::SlaveLinkHealth, Message::LinkHealth(l)) => {
                if topic != role_topic_health(l.role) {
                    return Err(Refusal::WrongRole);
                }
                self.health[slot(l.role)] = Some(l);
            }
            // The other topics' messages are valid but not drawn (commands, device traffic).
            (t, m) if t.message_kind() == Some(m.kind()) => {}
            _ => return Err(Refusal::WrongKind),
        }
        Ok(())
    }

    fn station(&self, role: StationRole, t_s: f64) -> StationView {
        let i = slot(role);
        let hb = self.heartbeat[i].as_ref();
        let traffic = self.traffic[i].as_ref();
        let ms = |us: u32| f64::from(us) / 1e3;
        StationView {
            heard: hb.is_some_and(|(at, _)| t_s - at <= SILENT_AFTER_S),
            state: hb.map(|(_, h)| h.state),
            fault: hb.and_then(|(_, h)| h.fault),
            heartbeat_age_s: hb.map(|(at, _)| (t_s - at).max(0.0)),
            rtt_p50_ms: traffic
                .filter(|t| t.rtt_samples > 0)
                .map(|t| ms(t.rtt_p50_us)),
            rtt_max_ms: traffic
                .filter(|t| t.rtt_samples > 0)
                .map(|t| ms(t.rtt_max_us)),
            loss: traffic
                .filter(|t| t.rx + t.seq_gaps > 0)
                .map(|t| t.seq_gaps as f64 / (t.rx + t.seq_gaps) as f64),
            playout_ms: traffic
                .filter(|_| role == StationRole::Slave)
                .map(|t| ms(t.playout_us)),
            hold_entries: self.health[i].map(|h| h.hold_entries),
        }
    }

    fn slave_view(&self, t_s: f64) -> Option<SlaveView> {
        let (at, s) = self.slave.as_ref()?;
        let q = s.q_rad.as_slice();
        let arm_m = if q.len() == 2 {
            let k = self
                .slave_robot
                .kinematics(&SVector::<f64, 2>::from_column_slice(q));
            let mut p = [0.0, 0.0];
            let mut arm = vec![p];
            for j in 0..self.slave_robot.n_links {
                let d = self.slave_robot.lengths[j];
                p = [p[0] + d * k.cos[j], p[1] + d * k.sin[j]];
                arm.push(p);
            }
            arm
        } else {
            // Not the paper's slave (an external robot of another shape): its end-effector only.
            vec![s.ee_position_m]
        };
        Some(SlaveView {
            q_rad: q.to_vec(),
            arm_m,
            ee_m: s.ee_position_m,
            ellipse: Ellipse::of(&s.manipulability, s.ee_position_m),
            yoshikawa: s.manipulability.det().max(0.0).sqrt(),
            state: s.state,
            fault: s.fault,
            seq: s.seq,
            master_session: s.master_session,
            age_s: (t_s - at).max(0.0),
        })
    }

    /// The frame at `t_s`; adds a point to the scrolling plot.
    pub fn frame(&mut self, t_s: f64) -> Frame {
        let slave = self.slave_view(t_s);
        let master = self.station(StationRole::Master, t_s);
        if let Some(s) = &slave {
            if self.history.len() == HISTORY_LEN {
                self.history.pop_front();
            }
            self.history.push_back(HistoryPoint {
                t_s,
                slave_yoshikawa: s.yoshikawa,
                rtt_ms: master.rtt_p50_ms,
            });
        }
        Frame {
            t_s,
            setpoint: self.setpoint.as_ref().map(|(at, s)| SetpointView {
                position_m: s.position_m,
                engaged: s.engaged,
                clutch: s.clutch,
                master_state: s.master_state,
                seq: s.seq,
                age_s: (t_s - at).max(0.0),
            }),
            slave,
            master,
            slave_station: self.station(StationRole::Slave, t_s),
            trace_m: self.trace.iter().copied().collect(),
            history: self.history.iter().copied().collect(),
            received: self.received.clone(),
            rejected: self.rejected.clone(),
        }
    }
}

const fn role_topic_traffic(role: StationRole) -> Topic {
    match role {
        StationRole::Master => Topic::MasterLinkTraffic,
        StationRole::Slave => Topic::SlaveLinkTraffic,
    }
}

const fn role_topic_health(role: StationRole) -> Topic {
    match role {
        StationRole::Master => Topic::MasterLinkHealth,
        StationRole::Slave => Topic::SlaveLinkHealth,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::{JointVec, encode_to_vec, keys};

    fn rig() -> Rig {
        Rig::new("view").expect("valid")
    }

    fn slave_state(q: [f64; 2], seq: u64) -> SlaveState {
        let robot = paper::slave();
        let ee = robot.forward(&SVector::from(q));
        SlaveState {
            seq,
            sent_ns: 1,
            q_rad: JointVec::try_from(q).expect("fits"),
            qd_radps: JointVec::try_from([0.0, 0.0]).expect("fits"),
            ee_position_m: [ee.x, ee.y],
            manipulability: Spd2::new(0.04, 0.01, 0.02).expect("spd"),
            state: TeleopState::Enabled,
            last_applied_setpoint_seq: seq,
            fault: None,
            session: 7,
            master_session: 9,
        }
    }

    fn bytes(m: impl Into<Message>) -> Vec<u8> {
        encode_to_vec(&m.into()).expect("valid")
    }

    #[test]
    fn the_arm_ends_where_the_slave_says_its_end_effector_is() {
        let mut m = Model::new(rig());
        let s = slave_state([0.2, 0.9], 1);
        m.ingest(&keys::slave_state(&rig()), &bytes(s), 0.5)
            .expect("taken");
        let f = m.frame(0.6);
        let v = f.slave.expect("a slave");
        assert_eq!(v.arm_m.len(), 3);
        assert_eq!(v.arm_m[0], [0.0, 0.0]);
        let tip = v.arm_m[2];
        assert!((tip[0] - s.ee_position_m[0]).abs() < 1e-12, "{tip:?}");
        assert!((tip[1] - s.ee_position_m[1]).abs() < 1e-12, "{tip:?}");
        // The first link is 0.34 m long.
        let l1 = (v.arm_m[1][0].powi(2) + v.arm_m[1][1].powi(2)).sqrt();
        assert!((l1 - 0.34).abs() < 1e-12);
        assert!((v.age_s - 0.1).abs() < 1e-12);
        assert_eq!(v.state, TeleopState::Enabled);
        assert_eq!(f.trace_m, vec![s.ee_position_m]);
        assert_eq!(f.received["slave/state"], 1);
    }

    #[test]
    fn an_ellipse_has_the_eigen_axes_of_its_matrix() {
        // diag(4, 1): axes 2 and 1 along x.
        let e = Ellipse::of(&Spd2::new(4.0, 0.0, 1.0).expect("spd"), [0.0, 0.0]);
        assert!((e.axes[0] - 2.0).abs() < 1e-12 && (e.axes[1] - 1.0).abs() < 1e-12);
        assert!(e.angle_rad.abs() < 1e-12);
        // Rotated by 30 degrees: R diag(4, 1) R^T.
        let (s, c) = 30f64.to_radians().sin_cos();
        let (a, b, d) = (4.0 * c * c + s * s, 3.0 * s * c, 4.0 * s * s + c * c);
        let e = Ellipse::of(&Spd2::new(a, b, d).expect("spd"), [1.0, 2.0]);
        assert!((e.axes[0] - 2.0).abs() < 1e-12 && (e.axes[1] - 1.0).abs() < 1e-12);
        assert!((e.angle_rad - 30f64.to_radians()).abs() < 1e-12);
        assert_eq!(e.center, [1.0, 2.0]);
    }

    #[test]
    fn bad_payloads_are_counted_by_topic_and_reason_and_change_nothing() {
        let r = rig();
        let mut m = Model::new(r.clone());
        let hb = Heartbeat {
            role: StationRole::Master,
            seq: 1,
            sent_ns: 1,
            state: TeleopState::Hold,
            fault: None,
        };
        let cases: [(String, Vec<u8>, &str); 5] = [
            (
                keys::slave_state(&r),
                vec![0xff; 7],
                "slave/state: wrong_version",
            ),
            (keys::slave_state(&r), bytes(hb), "slave/state: wrong_kind"),
            (
                keys::slave_heartbeat(&r),
                bytes(hb),
                "slave/heartbeat: wrong_role",
            ),
            (
                format!("teleop/{}/nothing", r.as_str()),
                bytes(hb),
                "other: unknown_key",
            ),
            (keys::setpoint(&r), Vec::new(), "master/setpoint: malformed"),
        ];
        for (key, payload, label) in &cases {
            assert!(m.ingest(key, payload, 1.0).is_err(), "{label}");
            let f = m.frame(1.0);
            assert_eq!(
                f.rejected.get(*label),
                Some(&1),
                "{label}: {:?}",
                f.rejected
            );
        }
        let f = m.frame(1.0);
        assert!(f.slave.is_none() && f.setpoint.is_none());
        assert_eq!(f.slave_station, StationView::default());
        assert!(f.received.is_empty());
    }

    #[test]
    fn stations_are_heard_from_their_heartbeats_and_go_silent() {
        let r = rig();
        let mut m = Model::new(r.clone());
        let hb = Heartbeat {
            role: StationRole::Slave,
            seq: 1,
            sent_ns: 1,
            state: TeleopState::Enabled,
            fault: None,
        };
        m.ingest(&keys::slave_heartbeat(&r), &bytes(hb), 2.0)
            .expect("taken");
        let s = m.frame(2.5).slave_station;
        assert!(s.heard);
        assert_eq!(s.state, Some(TeleopState::Enabled));
        let s = m.frame(2.0 + SILENT_AFTER_S + 0.1).slave_station;
        assert!(!s.heard, "{s:?}");
        assert_eq!(s.state, Some(TeleopState::Enabled));
        assert!(!m.frame(2.5).master.heard);
    }

    #[test]
    fn the_link_shows_the_masters_round_trip_and_loss() {
        let r = rig();
        let mut m = Model::new(r.clone());
        let t = LinkTraffic {
            role: StationRole::Master,
            seq: 1,
            sent_ns: 1,
            rx: 990,
            seq_gaps: 10,
            rtt_samples: 1000,
            rtt_p50_us: 450,
            rtt_max_us: 2_000,
            delivery_excess_max_us: 10,
            playout_us: 0,
        };
        m.ingest(&keys::link_traffic(&r, StationRole::Master), &bytes(t), 1.0)
            .expect("taken");
        let v = m.frame(1.0).master;
        assert_eq!(v.rtt_p50_ms, Some(0.45));
        assert_eq!(v.rtt_max_ms, Some(2.0));
        assert!((v.loss.expect("loss") - 0.01).abs() < 1e-12);
        assert_eq!(v.playout_ms, None);
        // A master's traffic on the slave's key is refused.
        assert_eq!(
            m.ingest(&keys::link_traffic(&r, StationRole::Slave), &bytes(t), 1.0),
            Err(Refusal::WrongRole)
        );
    }

    #[test]
    fn the_trace_and_history_are_bounded() {
        let r = rig();
        let mut m = Model::new(r.clone());
        for i in 0..(TRACE_LEN + 50) {
            let t = i as f64 * TRACE_STEP_S;
            m.ingest(
                &keys::slave_state(&r),
                &bytes(slave_state([0.2, 0.9], i as u64 + 1)),
                t,
            )
            .expect("taken");
            // Denser states than the trace's step add no point.
            m.ingest(
                &keys::slave_state(&r),
                &bytes(slave_state([0.2, 0.9], i as u64 + 1)),
                t + 0.001,
            )
            .expect("taken");
            let _ = m.frame(t);
        }
        let f = m.frame(1e6);
        assert_eq!(f.trace_m.len(), TRACE_LEN);
        assert_eq!(f.history.len(), HISTORY_LEN);
    }

    #[test]
    fn the_scene_has_the_w_path_and_the_slaves_links() {
        let s = Scene::new(&rig());
        assert_eq!(s.slave_links_m, vec![0.34, 0.375]);
        assert!(s.path.len() > 100);
        let start = Path::w_path().start();
        assert_eq!(s.path[0], [start.x, start.y]);
        // The path and the slave's base are inside what the page draws.
        let [x0, y0, x1, y1] = s.bounds_m;
        for p in s.path.iter().chain([&[0.0, 0.0]]) {
            assert!(
                (x0..=x1).contains(&p[0]) && (y0..=y1).contains(&p[1]),
                "{p:?}"
            );
        }
    }
}
