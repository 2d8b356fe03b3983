//! Recorder channels written once: a channel's fields are one table of (name, JSON type,
//! value) from which both its JSON schema and every message's JSON object are made, so the
//! two cannot drift apart. The tables of the messages both stations record (setpoints, slave
//! states, transitions, rejections) live here.
//!
//! Building a message allocates: [`RecordChannel::submit`] is for the recorder feeder and the
//! zenoh callbacks, never for the control thread.

use serde_json::{Value, json};

use protocol::{Setpoint, SlaveState};
use teleop::gate::RejectReason;
use teleop::machine::Transition;

use crate::recorder::{ChannelId, JsonType, Recorder, RecorderError, RecorderHandle};
use crate::recorder::{JsonType::Boolean, JsonType::Integer, JsonType::Number};
use crate::recorder::{JsonType::NumberArray, JsonType::String as Str, json_schema_object};

/// One field of a recorder channel: its name, its schema type and how to get it from a `T`.
pub struct Field<T> {
    /// Property name.
    pub name: &'static str,
    /// Its type in the JSON schema.
    pub ty: JsonType,
    /// Its value in a message.
    pub value: fn(&T) -> Value,
}

impl<T> Field<T> {
    /// The field `name` of type `ty`, valued by `value`.
    #[must_use]
    pub const fn new(name: &'static str, ty: JsonType, value: fn(&T) -> Value) -> Self {
        Self { name, ty, value }
    }
}

/// A field table (`const` tables of non-capturing closures, e.g.
/// `Field::new("seq", Integer, |s| json!(s.seq))`).
pub type Fields<T> = [Field<T>];

/// The JSON schema of a field table (a flat object, every field required, in table order).
#[must_use]
pub fn schema<T>(fields: &Fields<T>) -> Value {
    let props: Vec<(&str, JsonType)> = fields.iter().map(|f| (f.name, f.ty)).collect();
    json_schema_object(&props)
}

/// The JSON object of `v` under a field table.
#[must_use]
pub fn to_json<T>(fields: &Fields<T>, v: &T) -> Value {
    Value::Object(
        fields
            .iter()
            .map(|f| (f.name.to_owned(), (f.value)(v)))
            .collect(),
    )
}

/// A registered channel whose messages are `T`s under a field table.
pub struct RecordChannel<T: 'static> {
    id: ChannelId,
    fields: &'static Fields<T>,
}

impl<T> Clone for RecordChannel<T> {
    fn clone(&self) -> Self {
        *self
    }
}

impl<T> Copy for RecordChannel<T> {}

impl<T> RecordChannel<T> {
    /// Registers `topic` (schema `schema_name`) on `r` with the schema of `fields`.
    pub fn add(
        r: &Recorder,
        topic: &str,
        schema_name: &str,
        fields: &'static Fields<T>,
    ) -> Result<Self, RecorderError> {
        let id = r.add_channel(topic, schema_name, &schema(fields))?;
        Ok(Self { id, fields })
    }

    /// The channel's id.
    #[must_use]
    pub const fn id(&self) -> ChannelId {
        self.id
    }

    /// Queues `v` at `log_time_ns` (a full queue drops it, counted by the recorder).
    pub fn submit(&self, h: &RecorderHandle, log_time_ns: u64, v: &T) {
        let record = Record {
            fields: self.fields,
            v,
        };
        let _ = h.submit_json(self.id, log_time_ns, &record);
    }
}

/// One message of a channel, serialized straight from its field table (the fields in table
/// order): the same object as [`to_json`], without building a `Value` map of it first (no
/// key strings, no tree, no sort; this runs once per recorded message).
struct Record<'a, T: 'static> {
    fields: &'static Fields<T>,
    v: &'a T,
}

impl<T> serde::Serialize for Record<'_, T> {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeMap as _;
        let mut map = s.serialize_map(Some(self.fields.len()))?;
        for f in self.fields {
            map.serialize_entry(f.name, &(f.value)(self.v))?;
        }
        map.end()
    }
}

/// Declares a `Copy` struct of [`RecordChannel`]s and its `add(&Recorder)`, which registers
/// them in the order given: each field is `name: Type = (topic, schema name, field table)`.
///
/// ```
/// use station_runtime::records::{self, RecordChannel};
/// station_runtime::record_channels! {
///     /// The channels.
///     pub struct Channels {
///         /// States sent.
///         state_tx: protocol::SlaveState = ("/x/state_tx", "teleop.SlaveState", records::SLAVE_STATE),
///     }
/// }
/// let dir = tempfile::tempdir().unwrap();
/// let r = station_runtime::recorder::Recorder::create(dir.path().join("x.mcap")).unwrap();
/// let ch: Channels = Channels::add(&r).unwrap();
/// let _: RecordChannel<protocol::SlaveState> = ch.state_tx;
/// ```
#[macro_export]
macro_rules! record_channels {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident {
            $($(#[$fmeta:meta])* $field:ident: $ty:ty = ($topic:expr, $schema:expr, $table:expr)),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Copy)]
        $vis struct $name {
            $($(#[$fmeta])* pub $field: $crate::records::RecordChannel<$ty>,)+
        }

        impl $name {
            /// Registers the channels on `r`, in the order declared.
            pub fn add(
                r: &$crate::recorder::Recorder,
            ) -> ::std::result::Result<Self, $crate::recorder::RecorderError> {
                Ok(Self {
                    $($field: $crate::records::RecordChannel::add(r, $topic, $schema, $table)?,)+
                })
            }
        }
    };
}

/// A setpoint as recorded by the master (`/master/setpoint_tx`).
pub const SETPOINT: &Fields<Setpoint> = &[
    Field::new("seq", Integer, |s| json!(s.seq)),
    Field::new("sent_ns", Integer, |s| json!(s.sent_ns)),
    Field::new("position_m", NumberArray, |s| json!(s.position_m)),
    Field::new("velocity_mps", NumberArray, |s| json!(s.velocity_mps)),
    Field::new("engaged", Boolean, |s| json!(s.engaged)),
    Field::new("clutch", Boolean, |s| json!(s.clutch)),
    Field::new("master_state", Str, |s| json!(s.master_state.as_str())),
    Field::new("session", Integer, |s| json!(s.session)),
];

/// A received setpoint and when it arrived (monotonic ns).
#[derive(Debug, Clone, Copy)]
pub struct ArrivedSetpoint {
    /// The setpoint.
    pub setpoint: Setpoint,
    /// Arrival, `rt::monotonic_ns`.
    pub arrival_mono_ns: u64,
}

/// A setpoint as recorded by the slave (`/slave/setpoint_rx`), with its arrival time.
pub const ARRIVED_SETPOINT: &Fields<ArrivedSetpoint> = &[
    Field::new("seq", Integer, |a| json!(a.setpoint.seq)),
    Field::new("sent_ns", Integer, |a| json!(a.setpoint.sent_ns)),
    Field::new("arrival_mono_ns", Integer, |a| json!(a.arrival_mono_ns)),
    Field::new("position_m", NumberArray, |a| json!(a.setpoint.position_m)),
    Field::new("velocity_mps", NumberArray, |a| {
        json!(a.setpoint.velocity_mps)
    }),
    Field::new("engaged", Boolean, |a| json!(a.setpoint.engaged)),
    Field::new("clutch", Boolean, |a| json!(a.setpoint.clutch)),
    Field::new("master_state", Str, |a| {
        json!(a.setpoint.master_state.as_str())
    }),
    Field::new("session", Integer, |a| json!(a.setpoint.session)),
];

/// A slave state (`/master/slave_state_rx`, `/slave/state_tx`).
pub const SLAVE_STATE: &Fields<SlaveState> = &[
    Field::new("seq", Integer, |s| json!(s.seq)),
    Field::new("sent_ns", Integer, |s| json!(s.sent_ns)),
    Field::new("q_rad", NumberArray, |s| json!(s.q_rad.as_slice())),
    Field::new("qd_radps", NumberArray, |s| json!(s.qd_radps.as_slice())),
    Field::new("ee_position_m", NumberArray, |s| json!(s.ee_position_m)),
    Field::new("manipulability", NumberArray, |s| {
        json!(s.manipulability.to_array())
    }),
    Field::new("state", Str, |s| json!(s.state.as_str())),
    Field::new("last_applied_setpoint_seq", Integer, |s| {
        json!(s.last_applied_setpoint_seq)
    }),
    Field::new("session", Integer, |s| json!(s.session)),
    Field::new("master_session", Integer, |s| json!(s.master_session)),
];

/// A state-machine transition (`/<station>/transitions`).
pub const TRANSITION: &Fields<Transition> = &[
    Field::new("t_s", Number, |t| json!(t.t_s)),
    Field::new("from", Str, |t| json!(t.from)),
    Field::new("to", Str, |t| json!(t.to)),
    Field::new("reason", Str, |t| json!(t.reason)),
];

/// A rejected payload: why, and its length in bytes.
#[derive(Debug, Clone, Copy)]
pub struct Rejected {
    /// Why it was rejected.
    pub reason: RejectReason,
    /// Its length, bytes.
    pub len: usize,
}

/// A rejected payload (`/<station>/rejected`).
pub const REJECTED: &Fields<Rejected> = &[
    Field::new("reason", Str, |r| json!(r.reason.as_str())),
    Field::new("len", Integer, |r| json!(r.len)),
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schema_and_message_have_the_same_fields_in_table_order() {
        let s = schema(SLAVE_STATE);
        let required: Vec<&str> = s["required"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        assert_eq!(required[..3], ["seq", "sent_ns", "q_rad"]);
        let msg = to_json(SLAVE_STATE, &SlaveState::default());
        let mut keys: Vec<&str> = msg
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        let mut want = required.clone();
        keys.sort_unstable();
        want.sort_unstable();
        assert_eq!(keys, want);
        assert_eq!(s["properties"]["q_rad"]["type"], "array");
    }

    #[test]
    fn a_submitted_record_is_the_object_of_its_table() {
        let s = SlaveState {
            seq: 7,
            q_rad: protocol::JointVec::from_slice(&[0.1, -0.2]).unwrap(),
            ..SlaveState::default()
        };
        let record = Record {
            fields: SLAVE_STATE,
            v: &s,
        };
        let bytes = serde_json::to_vec(&record).unwrap();
        let back: Value = serde_json::from_slice(&bytes).unwrap();
        assert_eq!(back, to_json(SLAVE_STATE, &s));
    }

    #[test]
    fn the_master_setpoint_record_matches_its_serde_form() {
        let sp = Setpoint {
            seq: 3,
            position_m: [0.1, 0.2],
            ..Setpoint::default()
        };
        assert_eq!(to_json(SETPOINT, &sp), serde_json::to_value(sp).unwrap());
    }
}
