//! The ROS 2 messages the bridge publishes, as serde structs laid out field for field as their
//! `.msg` definitions (Jazzy), and their CDR encoding ([`to_cdr`]).
//!
//! CDR here is what rmw_zenoh_cpp writes (`rmw_zenoh_cpp/src/detail/cdr.cpp`, Jazzy: Fast CDR
//! with `CdrVersion::DDS_CDR` and the host's byte order, which is little endian on every
//! platform ROS 2 Jazzy ships for): the 4-byte encapsulation header `00 01 00 00`
//! (CDR_LE, options 0), then the fields in declaration order, each aligned to its size
//! counted from the end of the header; a `string` is a `uint32` length including the
//! terminating NUL, the bytes, the NUL; a `sequence<T>` a `uint32` count and the elements.
//! The `cdr` crate writes exactly that ([`cdr::CdrLe`]).

use serde::Serialize;

/// Why a message could not be encoded (a string too long for CDR's 32-bit length).
#[derive(Debug, thiserror::Error)]
#[error("CDR encoding failed: {0}")]
pub struct CdrError(#[from] cdr::Error);

/// Encodes `msg` as rmw_zenoh does: the CDR_LE encapsulation header, then the body.
///
/// ```
/// use teleop_ros_bridge::ros_msgs::{to_cdr, StringMsg};
/// let bytes = to_cdr(&StringMsg { data: "hi".into() }).expect("encodes");
/// assert_eq!(bytes, [0, 1, 0, 0, 3, 0, 0, 0, b'h', b'i', 0]);
/// ```
pub fn to_cdr<T: Serialize>(msg: &T) -> Result<Vec<u8>, CdrError> {
    Ok(cdr::serialize::<_, _, cdr::CdrLe>(msg, cdr::Infinite)?)
}

/// `builtin_interfaces/msg/Time`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct Time {
    /// Seconds since the UNIX epoch.
    pub sec: i32,
    /// Nanoseconds within the second, `0..1_000_000_000`.
    pub nanosec: u32,
}

/// Why a time in nanoseconds has no [`Time`] (beyond `i32` seconds, year 2038).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{ns} ns since the epoch does not fit builtin_interfaces/Time (i32 seconds)")]
pub struct StampOutOfRange {
    /// The time, ns since the UNIX epoch.
    pub ns: u64,
}

impl Time {
    /// The time `ns` nanoseconds after the UNIX epoch.
    ///
    /// ```
    /// use teleop_ros_bridge::ros_msgs::Time;
    /// let t = Time::from_unix_ns(1_700_000_000_123_456_789).expect("in range");
    /// assert_eq!((t.sec, t.nanosec), (1_700_000_000, 123_456_789));
    /// assert!(Time::from_unix_ns(u64::MAX).is_err());
    /// ```
    pub fn from_unix_ns(ns: u64) -> Result<Self, StampOutOfRange> {
        let sec = i32::try_from(ns / 1_000_000_000).map_err(|_| StampOutOfRange { ns })?;
        // The remainder is below 1e9, so it fits.
        let nanosec = u32::try_from(ns % 1_000_000_000).map_err(|_| StampOutOfRange { ns })?;
        Ok(Self { sec, nanosec })
    }
}

/// `std_msgs/msg/Header`.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize)]
pub struct Header {
    /// Time of the data.
    pub stamp: Time,
    /// Frame the data is expressed in.
    pub frame_id: String,
}

/// `sensor_msgs/msg/JointState`.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct JointState {
    /// Stamp and frame.
    pub header: Header,
    /// Joint names.
    pub name: Vec<String>,
    /// Positions, rad.
    pub position: Vec<f64>,
    /// Velocities, rad/s.
    pub velocity: Vec<f64>,
    /// Efforts, N m (the bridge leaves it empty).
    pub effort: Vec<f64>,
}

/// `geometry_msgs/msg/Point`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Point {
    /// m.
    pub x: f64,
    /// m.
    pub y: f64,
    /// m.
    pub z: f64,
}

/// `geometry_msgs/msg/Quaternion`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Quaternion {
    /// x.
    pub x: f64,
    /// y.
    pub y: f64,
    /// z.
    pub z: f64,
    /// w.
    pub w: f64,
}

impl Quaternion {
    /// No rotation.
    pub const IDENTITY: Self = Self {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    };
}

/// `geometry_msgs/msg/Pose`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Pose {
    /// Position, m.
    pub position: Point,
    /// Orientation.
    pub orientation: Quaternion,
}

/// `geometry_msgs/msg/PoseStamped`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseStamped {
    /// Stamp and frame.
    pub header: Header,
    /// The pose.
    pub pose: Pose,
}

/// `std_msgs/msg/String`.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize)]
pub struct StringMsg {
    /// The text.
    pub data: String,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn le_u32(v: u32) -> Vec<u8> {
        v.to_le_bytes().to_vec()
    }
    fn le_f64(v: f64) -> Vec<u8> {
        v.to_le_bytes().to_vec()
    }
    /// A CDR string: u32 length with the NUL, the bytes, the NUL.
    fn cdr_str(s: &str) -> Vec<u8> {
        let mut out = le_u32(u32::try_from(s.len() + 1).expect("short"));
        out.extend_from_slice(s.as_bytes());
        out.push(0);
        out
    }
    /// Zero bytes up to the next multiple of `align`, counted after the 4-byte header.
    fn pad(out: &mut Vec<u8>, align: usize) {
        while (out.len() - 4) % align != 0 {
            out.push(0);
        }
    }

    /// The bytes built here by hand from the CDR rules, field by field, not by the `cdr` crate.
    #[test]
    fn joint_state_bytes_are_cdr_le_field_by_field() {
        let msg = JointState {
            header: Header {
                stamp: Time {
                    sec: 1_700_000_000,
                    nanosec: 5,
                },
                frame_id: "base".into(),
            },
            name: vec!["theta1".into(), "theta2".into()],
            position: vec![0.5, -1.25],
            velocity: vec![0.125, 2.0],
            effort: vec![],
        };
        let mut want = vec![0, 1, 0, 0];
        want.extend(1_700_000_000_i32.to_le_bytes());
        want.extend(le_u32(5));
        want.extend(cdr_str("base")); // 4 + 5 bytes: ends at 17 after the header
        pad(&mut want, 4);
        want.extend(le_u32(2));
        want.extend(cdr_str("theta1"));
        pad(&mut want, 4);
        want.extend(cdr_str("theta2"));
        pad(&mut want, 4);
        want.extend(le_u32(2));
        pad(&mut want, 8);
        want.extend(le_f64(0.5));
        want.extend(le_f64(-1.25));
        want.extend(le_u32(2));
        pad(&mut want, 8);
        want.extend(le_f64(0.125));
        want.extend(le_f64(2.0));
        want.extend(le_u32(0));
        assert_eq!(to_cdr(&msg).expect("encodes"), want);
    }

    #[test]
    fn pose_stamped_bytes_are_cdr_le_field_by_field() {
        let msg = PoseStamped {
            header: Header {
                stamp: Time { sec: 7, nanosec: 9 },
                frame_id: "teleop_task".into(),
            },
            pose: Pose {
                position: Point {
                    x: 0.3,
                    y: -0.1,
                    z: 0.0,
                },
                orientation: Quaternion::IDENTITY,
            },
        };
        let mut want = vec![0, 1, 0, 0];
        want.extend(7_i32.to_le_bytes());
        want.extend(le_u32(9));
        want.extend(cdr_str("teleop_task")); // 8 + 4 + 12 = 24: already 8-aligned
        pad(&mut want, 8);
        for v in [0.3, -0.1, 0.0, 0.0, 0.0, 0.0, 1.0] {
            want.extend(le_f64(v));
        }
        assert_eq!(want.len(), 4 + 24 + 56);
        assert_eq!(to_cdr(&msg).expect("encodes"), want);
    }

    #[test]
    fn string_bytes_are_cdr_le() {
        let mut want = vec![0, 1, 0, 0];
        want.extend(cdr_str("fault: tracking_error"));
        assert_eq!(
            to_cdr(&StringMsg {
                data: "fault: tracking_error".into()
            })
            .expect("encodes"),
            want
        );
        assert_eq!(
            to_cdr(&StringMsg::default()).expect("encodes"),
            [0, 1, 0, 0, 1, 0, 0, 0, 0]
        );
    }

    #[test]
    fn time_splits_nanoseconds() {
        assert_eq!(
            Time::from_unix_ns(0).expect("in range"),
            Time { sec: 0, nanosec: 0 }
        );
        assert_eq!(
            Time::from_unix_ns(2_999_999_999).expect("in range"),
            Time {
                sec: 2,
                nanosec: 999_999_999
            }
        );
        let last = u64::try_from(i32::MAX).expect("positive") * 1_000_000_000 + 999_999_999;
        assert!(Time::from_unix_ns(last).is_ok());
        assert_eq!(
            Time::from_unix_ns(last + 1),
            Err(StampOutOfRange { ns: last + 1 })
        );
    }
}
