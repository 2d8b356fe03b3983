//! rmw_zenoh's conventions (ROS 2 **Jazzy**, rmw_zenoh_cpp 0.2.x) that a ROS 2 node must see
//! for our publications to be its topics: the key expression of a topic, the graph's
//! liveliness tokens (with the QoS encoding), an entity's GID and the attachment on every
//! sample. Pure functions of their inputs: no session, no I/O.
//!
//! Sources (read, not copied), the Jazzy release of rmw_zenoh_cpp 0.2.10
//! (`ros2-gbp/rmw_zenoh-release`, tag `release/jazzy/rmw_zenoh_cpp/0.2.10-1`, which is the
//! upstream `jazzy` branch's `rmw_zenoh_cpp/`), and `docs/design.md` of its 0.2.9 upstream
//! import (tag `upstream/0.2.9`):
//!
//! - topic key expression, `src/detail/liveliness_utils.cpp` (`TopicInfo::TopicInfo`):
//!   `<domain_id>/<topic name without its leading and trailing '/'>/<type name>/<type hash>`;
//! - type name, `src/detail/type_support_common.cpp` (`_create_type_name`):
//!   `<package>::msg::dds_::<Name>_`;
//! - liveliness tokens, `liveliness_utils.cpp` (`Entity::Entity`, `mangle_name`) and
//!   design.md "Graph Cache": `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/<enclave>/
//!   <namespace>/<node name>[/<topic>/<type name>/<type hash>/<qos>]`, each name with its `/`
//!   replaced by `%`, a node's entity id its node id (`rmw_node_data.cpp`);
//! - QoS, `liveliness_utils.cpp` (`qos_to_keyexpr`) against the defaults of `src/detail/qos.cpp`
//!   (reliable, volatile, keep-last 42, infinite deadline, lifespan and lease, automatic
//!   liveliness): a field equal to its default is left empty;
//! - GID, `liveliness_utils.cpp`: XXH3-128 (seed 0) of the whole liveliness key expression,
//!   its low 64 bits then its high 64 bits, each in the host's (little-endian) order;
//! - attachment, `src/detail/attachment_helpers.cpp` (`AttachmentData::serialize_to_zbytes`,
//!   since 0.2.4: "Change serialization format in attachment_helpers.cpp (#605)") and
//!   design.md "Publishers": zenoh-ext serialization of `int64` sequence number (from 1, per
//!   publisher, `rmw_publisher_data.cpp`), `int64` source timestamp (ns since the UNIX epoch)
//!   and `std::array<uint8_t, 16>` GID, which zenoh-cpp writes as a sequence: a LEB128 length
//!   (`0x10`) and the 16 bytes (`zenoh/api/ext/serialization.hxx`); 33 bytes in all.

use core::fmt;

/// A ROS 2 message type as rmw_zenoh names it on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RosType {
    /// The ROS name, `package/msg/Name`.
    pub ros_name: &'static str,
    /// The DDS name rmw_zenoh puts in keys, `package::msg::dds_::Name_`.
    pub dds_name: &'static str,
    /// The REP-2011 type hash, `RIHS01_<64 hex digits>`.
    pub type_hash: &'static str,
}

// The type hashes (REP-2011 `RIHS01`, SHA-256 of the type description of the Jazzy message
// definitions). Where each value comes from:
// - std_msgs/msg/String: rmw_zenoh's docs/design.md (upstream 0.2.9, Jazzy), the `chatter`
//   examples; also computed by rosbags 0.11.9 (`get_typestore(Stores.ROS2_JAZZY)
//   .hash_rihs01(...)`, an independent REP-2011 implementation from the Jazzy definitions);
// - sensor_msgs/msg/JointState and geometry_msgs/msg/PoseStamped: computed by rosbags 0.11.9
//   in the same way. `tests/python/test_golden.py` recomputes all three with rosbags and
//   fails if a constant here differs; rosbags' String value equals design.md's, which checks
//   that computation against rmw_zenoh's own published value.

/// `sensor_msgs/msg/JointState`.
pub const JOINT_STATE: RosType = RosType {
    ros_name: "sensor_msgs/msg/JointState",
    dds_name: "sensor_msgs::msg::dds_::JointState_",
    type_hash: "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e",
};

/// `geometry_msgs/msg/PoseStamped`.
pub const POSE_STAMPED: RosType = RosType {
    ros_name: "geometry_msgs/msg/PoseStamped",
    dds_name: "geometry_msgs::msg::dds_::PoseStamped_",
    type_hash: "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
};

/// `std_msgs/msg/String`.
pub const STRING: RosType = RosType {
    ros_name: "std_msgs/msg/String",
    dds_name: "std_msgs::msg::dds_::String_",
    type_hash: "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
};

/// Every type the bridge publishes.
pub const TYPES: &[RosType] = &[JOINT_STATE, POSE_STAMPED, STRING];

/// Why a ROS name was rejected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum NameError {
    /// A topic name or namespace must be absolute here (start with `/`).
    #[error("{what} {name:?} must start with '/'")]
    NotAbsolute {
        /// What the name is.
        what: &'static str,
        /// The name.
        name: String,
    },
    /// A token (between two `/`) is empty, starts with a digit or holds a character other than
    /// `[A-Za-z0-9_]`.
    #[error(
        "{what} {name:?}: each part must be non-empty, of letters, digits and '_', and not start with a digit"
    )]
    BadToken {
        /// What the name is.
        what: &'static str,
        /// The name.
        name: String,
    },
}

fn valid_token(t: &str) -> bool {
    !t.is_empty()
        && !t.starts_with(|c: char| c.is_ascii_digit())
        && t.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
}

/// Checks an absolute topic name (`/a/b_c`), a namespace (`/` or `/a/b`) or, with
/// `absolute == false`, a node name (`teleop_ros_bridge`), as ROS 2 accepts them (without
/// `~` or substitutions).
///
/// ```
/// use teleop_ros_bridge::rmw::check_name;
/// assert!(check_name("topic", "/teleop/slave/joint_states", true).is_ok());
/// assert!(check_name("namespace", "/", true).is_ok());
/// assert!(check_name("topic", "/teleop/bench-1", true).is_err());
/// assert!(check_name("node name", "bridge", false).is_ok());
/// ```
pub fn check_name(what: &'static str, name: &str, absolute: bool) -> Result<(), NameError> {
    let bad = || NameError::BadToken {
        what,
        name: name.to_owned(),
    };
    if !absolute {
        return if valid_token(name) {
            Ok(())
        } else {
            Err(bad())
        };
    }
    let Some(rest) = name.strip_prefix('/') else {
        return Err(NameError::NotAbsolute {
            what,
            name: name.to_owned(),
        });
    };
    if rest.is_empty() && what == "namespace" {
        return Ok(());
    }
    if rest.split('/').all(valid_token) {
        Ok(())
    } else {
        Err(bad())
    }
}

/// `name` with each `/` replaced by `%` (rmw_zenoh's `mangle_name`).
///
/// ```
/// assert_eq!(teleop_ros_bridge::rmw::mangle("/a/b"), "%a%b");
/// ```
#[must_use]
pub fn mangle(name: &str) -> String {
    name.replace('/', "%")
}

/// The Zenoh key expression of a topic: `<domain>/<topic without its outer '/'>/<dds
/// name>/<type hash>`.
///
/// ```
/// use teleop_ros_bridge::rmw::{topic_keyexpr, STRING};
/// assert_eq!(
///     topic_keyexpr(0, "/chatter", &STRING),
///     "0/chatter/std_msgs::msg::dds_::String_/\
///      RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
/// );
/// ```
#[must_use]
pub fn topic_keyexpr(domain_id: u32, topic: &str, ty: &RosType) -> String {
    let name = topic.strip_prefix('/').unwrap_or(topic);
    let name = name.strip_suffix('/').unwrap_or(name);
    format!("{domain_id}/{name}/{}/{}", ty.dds_name, ty.type_hash)
}

/// QoS reliability (values of `rmw_qos_reliability_policy_e`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reliability {
    /// `RMW_QOS_POLICY_RELIABILITY_RELIABLE` (1), rmw_zenoh's default.
    Reliable = 1,
    /// `RMW_QOS_POLICY_RELIABILITY_BEST_EFFORT` (2).
    BestEffort = 2,
}

/// The QoS of a publisher the bridge declares: volatile, keep-last `depth`, infinite deadline,
/// lifespan and lease, automatic liveliness (a transient-local one would need a publication
/// cache the bridge does not keep).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Reliability.
    pub reliability: Reliability,
    /// Keep-last depth.
    pub depth: usize,
}

/// rmw_zenoh's default keep-last depth (`RMW_ZENOH_DEFAULT_HISTORY_DEPTH`, `qos.cpp`).
pub const DEFAULT_DEPTH: usize = 42;

impl Default for Qos {
    /// Reliable, keep-last 10 (rclcpp's usual `QoS(10)`).
    fn default() -> Self {
        Self {
            reliability: Reliability::Reliable,
            depth: 10,
        }
    }
}

impl Qos {
    /// The QoS part of a liveliness token (rmw_zenoh's `qos_to_keyexpr`):
    /// `<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:
    /// <liveliness>,<lease s>,<ns>`, each field empty when it is rmw_zenoh's default.
    ///
    /// ```
    /// use teleop_ros_bridge::rmw::{Qos, Reliability};
    /// assert_eq!(Qos::default().to_keyexpr(), "::,10:,:,:,,");
    /// let be = Qos { reliability: Reliability::BestEffort, depth: 42 };
    /// assert_eq!(be.to_keyexpr(), "2::,:,:,:,,");
    /// ```
    #[must_use]
    pub fn to_keyexpr(&self) -> String {
        let reliability = match self.reliability {
            Reliability::Reliable => String::new(),
            r => (r as u8).to_string(),
        };
        let depth = if self.depth == DEFAULT_DEPTH {
            String::new()
        } else {
            self.depth.to_string()
        };
        // Durability volatile, history keep-last, deadline, lifespan, liveliness and lease:
        // all rmw_zenoh's defaults, so empty.
        format!("{reliability}::,{depth}:,:,:,,")
    }
}

/// The node the bridge appears as.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NodeInfo {
    /// `ROS_DOMAIN_ID`.
    pub domain_id: u32,
    /// The node's Zenoh session id as rmw_zenoh prints it (`zenoh::session::ZenohId`'s
    /// `Display`, which zenoh-c's `z_id_to_string` also uses).
    pub zid: String,
    /// The node's id within its context.
    pub node_id: u64,
    /// SROS enclave, `/` when none.
    pub enclave: String,
    /// Namespace, `/` for none.
    pub namespace: String,
    /// Node name.
    pub name: String,
}

/// An entity kind of the ROS graph.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    Node,
    Publisher,
}

impl fmt::Display for Kind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Kind::Node => "NN",
            Kind::Publisher => "MP",
        })
    }
}

/// rmw_zenoh's admin space for the graph's liveliness tokens.
pub const ADMIN_SPACE: &str = "@ros2_lv";

fn entity_prefix(node: &NodeInfo, entity_id: u64, kind: Kind) -> String {
    format!(
        "{ADMIN_SPACE}/{}/{}/{}/{entity_id}/{kind}/{}/{}/{}",
        node.domain_id,
        node.zid,
        node.node_id,
        mangle(&node.enclave),
        mangle(&node.namespace),
        mangle(&node.name),
    )
}

/// The node's liveliness token (its entity id is its node id).
///
/// ```
/// use teleop_ros_bridge::rmw::{node_token, NodeInfo};
/// let node = NodeInfo {
///     domain_id: 2, zid: "aac3178e146ba6f1fc6e6a4085e77f21".into(), node_id: 0,
///     enclave: "/".into(), namespace: "/".into(), name: "listener".into(),
/// };
/// assert_eq!(node_token(&node), "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener");
/// ```
#[must_use]
pub fn node_token(node: &NodeInfo) -> String {
    entity_prefix(node, node.node_id, Kind::Node)
}

/// A publisher's liveliness token.
#[must_use]
pub fn publisher_token(
    node: &NodeInfo,
    entity_id: u64,
    topic: &str,
    ty: &RosType,
    qos: &Qos,
) -> String {
    format!(
        "{}/{}/{}/{}/{}",
        entity_prefix(node, entity_id, Kind::Publisher),
        mangle(topic),
        mangle(ty.dds_name),
        mangle(ty.type_hash),
        qos.to_keyexpr()
    )
}

/// An entity's GID: XXH3-128 of its liveliness token, low 64 bits first, little endian.
#[must_use]
pub fn gid(token: &str) -> [u8; 16] {
    let h = xxhash_rust::xxh3::xxh3_128(token.as_bytes());
    let mut out = [0u8; 16];
    out[..8].copy_from_slice(&(h as u64).to_le_bytes());
    out[8..].copy_from_slice(&((h >> 64) as u64).to_le_bytes());
    out
}

/// Length of an [`Attachment`] on the wire.
pub const ATTACHMENT_LEN: usize = 33;

/// The attachment rmw_zenoh puts on (and requires of) every sample of a topic.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Attachment {
    /// Per publisher, from 1.
    pub sequence_number: i64,
    /// When the sample was published, ns since the UNIX epoch.
    pub source_timestamp_ns: i64,
    /// The publisher's [`gid`].
    pub source_gid: [u8; 16],
}

impl Attachment {
    /// The 33 bytes: sequence number (i64 LE), timestamp (i64 LE), `0x10` (the GID's LEB128
    /// length), the GID.
    #[must_use]
    pub fn to_bytes(&self) -> [u8; ATTACHMENT_LEN] {
        let mut out = [0u8; ATTACHMENT_LEN];
        out[..8].copy_from_slice(&self.sequence_number.to_le_bytes());
        out[8..16].copy_from_slice(&self.source_timestamp_ns.to_le_bytes());
        out[16] = 16;
        out[17..].copy_from_slice(&self.source_gid);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn demo_node(zid: &str, name: &str) -> NodeInfo {
        NodeInfo {
            domain_id: 2,
            zid: zid.into(),
            node_id: 0,
            enclave: "/".into(),
            namespace: "/".into(),
            name: name.into(),
        }
    }

    /// design.md's `talker` example, rebuilt from its parts (its QoS, depth 7).
    #[test]
    fn publisher_token_matches_design_md_talker_example() {
        let node = demo_node("8b20917502ee955ac4476e0266340d5c", "talker");
        let qos = Qos {
            reliability: Reliability::Reliable,
            depth: 7,
        };
        assert_eq!(
            publisher_token(&node, 10, "/chatter", &STRING, &qos),
            "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/\
             std_msgs::msg::dds_::String_/\
             RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,"
        );
    }

    #[test]
    fn tokens_mangle_namespace_and_topic() {
        let node = NodeInfo {
            domain_id: 0,
            zid: "1f".into(),
            node_id: 3,
            enclave: "/".into(),
            namespace: "/lab/rig_a".into(),
            name: "teleop_ros_bridge".into(),
        };
        assert_eq!(
            node_token(&node),
            "@ros2_lv/0/1f/3/3/NN/%/%lab%rig_a/teleop_ros_bridge"
        );
        let t = publisher_token(
            &node,
            4,
            "/teleop/slave/joint_states",
            &JOINT_STATE,
            &Qos::default(),
        );
        assert_eq!(
            t,
            format!(
                "@ros2_lv/0/1f/3/4/MP/%/%lab%rig_a/teleop_ros_bridge/%teleop%slave%joint_states/\
                 sensor_msgs::msg::dds_::JointState_/{}/::,10:,:,:,,",
                JOINT_STATE.type_hash
            )
        );
        // rmw_zenoh's parser rejects a token with an empty part and needs 13 of them.
        let parts: Vec<&str> = t.split('/').collect();
        assert_eq!(parts.len(), 13);
        assert!(parts.iter().all(|p| !p.is_empty()), "{t}");
    }

    #[test]
    fn topic_keyexprs_strip_outer_slashes_and_keep_inner_ones() {
        assert_eq!(
            topic_keyexpr(0, "/robot1/chatter", &STRING),
            format!(
                "0/robot1/chatter/std_msgs::msg::dds_::String_/{}",
                STRING.type_hash
            )
        );
        assert_eq!(
            topic_keyexpr(7, "/teleop/master/setpoint", &POSE_STAMPED),
            format!(
                "7/teleop/master/setpoint/geometry_msgs::msg::dds_::PoseStamped_/{}",
                POSE_STAMPED.type_hash
            )
        );
    }

    #[test]
    fn qos_fields_other_than_defaults_are_written() {
        let q = Qos {
            reliability: Reliability::BestEffort,
            depth: 5,
        };
        assert_eq!(q.to_keyexpr(), "2::,5:,:,:,,");
        let q = Qos {
            reliability: Reliability::Reliable,
            depth: DEFAULT_DEPTH,
        };
        assert_eq!(q.to_keyexpr(), "::,:,:,:,,");
    }

    /// XXH3-128 of the empty input (as `xxhsum -H2` and PyPI's `xxhash` print it, high half
    /// first) pins the byte order of the GID; `tests/python` checks real tokens' GIDs.
    #[test]
    fn gid_is_xxh3_128_low_half_first() {
        // XXH3_128bits("") = 99aa06d3014798d86001c324468d497f (high64 || low64 canonical).
        let g = gid("");
        let high = 0x99aa_06d3_0147_98d8_u64;
        let low = 0x6001_c324_468d_497f_u64;
        assert_eq!(&g[..8], &low.to_le_bytes());
        assert_eq!(&g[8..], &high.to_le_bytes());
    }

    #[test]
    fn attachment_layout() {
        let a = Attachment {
            sequence_number: 1,
            source_timestamp_ns: 0x0102_0304_0506_0708,
            source_gid: core::array::from_fn(|i| u8::try_from(0xa0 + i).expect("small")),
        };
        let b = a.to_bytes();
        assert_eq!(&b[..8], &[1, 0, 0, 0, 0, 0, 0, 0]);
        assert_eq!(&b[8..16], &[8, 7, 6, 5, 4, 3, 2, 1]);
        assert_eq!(b[16], 0x10);
        assert_eq!(b[17], 0xa0);
        assert_eq!(b[32], 0xaf);
    }

    #[test]
    fn names_are_checked() {
        for ok in ["/a", "/teleop/slave/joint_states", "/_x/y1"] {
            assert!(check_name("topic", ok, true).is_ok(), "{ok}");
        }
        for bad in ["a", "/", "/a//b", "/a/", "/1a", "/a-b", "/a b", "/a/~"] {
            assert!(check_name("topic", bad, true).is_err(), "{bad}");
        }
        assert!(check_name("namespace", "/", true).is_ok());
        assert!(check_name("node name", "x/y", false).is_err());
        assert!(check_name("node name", "", false).is_err());
    }
}
