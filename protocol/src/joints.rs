//! Fixed-capacity joint vector.

use core::fmt;
use core::ops::Deref;

use serde::de::{SeqAccess, Visitor};
use serde::ser::SerializeSeq;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// Joint values (angles in rad, rates in rad/s or torques in N·m, depending
/// on the field) for up to [`JointVec::CAPACITY`] joints.
///
/// The storage is inline (`[f64; 8]` plus a length): no heap allocation, and
/// the type is `Copy`, so a decoded message can be moved through a lock-free
/// buffer into a real-time thread.
///
/// On the wire it is a length-prefixed sequence of `f64`; equality compares
/// only the used entries.
///
/// ```
/// use protocol::JointVec;
/// let q = JointVec::from_slice(&[0.1, -0.2, 0.3]).expect("3 <= capacity");
/// assert_eq!(q.len(), 3);
/// assert_eq!(&q[..], &[0.1, -0.2, 0.3]);
/// assert!(JointVec::from_slice(&[0.0; 9]).is_err());
/// ```
#[derive(Clone, Copy)]
pub struct JointVec {
    len: u8,
    data: [f64; JointVec::CAPACITY],
}

/// A joint vector would hold more than [`JointVec::CAPACITY`] entries.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("joint vector of length {len} exceeds capacity {capacity}")]
#[non_exhaustive]
pub struct CapacityError {
    /// The length that was asked for.
    pub len: usize,
    /// [`JointVec::CAPACITY`].
    pub capacity: usize,
}

impl JointVec {
    /// Maximum number of joints a message can carry.
    pub const CAPACITY: usize = 8;

    /// An empty joint vector.
    ///
    /// ```
    /// assert!(protocol::JointVec::new().is_empty());
    /// ```
    #[must_use]
    pub const fn new() -> Self {
        Self {
            len: 0,
            data: [0.0; Self::CAPACITY],
        }
    }

    /// Copies `values` into a joint vector, failing if there are more than
    /// [`JointVec::CAPACITY`] of them.
    ///
    /// ```
    /// let qd = protocol::JointVec::from_slice(&[1.0, 2.0]).expect("fits");
    /// assert_eq!(qd.as_slice(), &[1.0, 2.0]);
    /// ```
    pub fn from_slice(values: &[f64]) -> Result<Self, CapacityError> {
        if values.len() > Self::CAPACITY {
            return Err(CapacityError {
                len: values.len(),
                capacity: Self::CAPACITY,
            });
        }
        let mut out = Self::new();
        out.data[..values.len()].copy_from_slice(values);
        // Cannot truncate: values.len() <= CAPACITY = 8.
        out.len = values.len() as u8;
        Ok(out)
    }

    /// Appends one value, failing (and leaving `self` unchanged) when full.
    ///
    /// ```
    /// let mut q = protocol::JointVec::new();
    /// q.push(0.5).expect("room for one");
    /// assert_eq!(q.as_slice(), &[0.5]);
    /// ```
    pub fn push(&mut self, value: f64) -> Result<(), CapacityError> {
        let len = self.len();
        if len >= Self::CAPACITY {
            return Err(CapacityError {
                len: len + 1,
                capacity: Self::CAPACITY,
            });
        }
        self.data[len] = value;
        self.len += 1;
        Ok(())
    }

    /// Removes all entries.
    ///
    /// ```
    /// let mut q = protocol::JointVec::from_slice(&[1.0]).expect("fits");
    /// q.clear();
    /// assert!(q.is_empty());
    /// ```
    pub fn clear(&mut self) {
        self.len = 0;
        self.data = [0.0; Self::CAPACITY];
    }

    /// The used entries.
    ///
    /// ```
    /// let q = protocol::JointVec::from_slice(&[1.0, 2.0]).expect("fits");
    /// assert_eq!(q.as_slice().len(), 2);
    /// ```
    #[must_use]
    pub fn as_slice(&self) -> &[f64] {
        &self.data[..self.len()]
    }

    /// The used entries, mutable (the length stays fixed).
    ///
    /// ```
    /// let mut q = protocol::JointVec::from_slice(&[1.0, 2.0]).expect("fits");
    /// q.as_mut_slice()[1] = 3.0;
    /// assert_eq!(q.as_slice(), &[1.0, 3.0]);
    /// ```
    pub fn as_mut_slice(&mut self) -> &mut [f64] {
        let len = self.len();
        &mut self.data[..len]
    }

    /// Number of used entries.
    ///
    /// ```
    /// assert_eq!(protocol::JointVec::from_slice(&[0.0; 4]).expect("fits").len(), 4);
    /// ```
    #[must_use]
    pub fn len(&self) -> usize {
        usize::from(self.len)
    }

    /// `true` when no entry is used.
    ///
    /// ```
    /// assert!(protocol::JointVec::default().is_empty());
    /// ```
    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl Default for JointVec {
    fn default() -> Self {
        Self::new()
    }
}

impl Deref for JointVec {
    type Target = [f64];
    fn deref(&self) -> &[f64] {
        self.as_slice()
    }
}

impl PartialEq for JointVec {
    fn eq(&self, other: &Self) -> bool {
        self.as_slice() == other.as_slice()
    }
}

impl fmt::Debug for JointVec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list().entries(self.as_slice()).finish()
    }
}

impl TryFrom<&[f64]> for JointVec {
    type Error = CapacityError;
    fn try_from(values: &[f64]) -> Result<Self, CapacityError> {
        Self::from_slice(values)
    }
}

impl<const N: usize> TryFrom<[f64; N]> for JointVec {
    type Error = CapacityError;
    fn try_from(values: [f64; N]) -> Result<Self, CapacityError> {
        Self::from_slice(&values)
    }
}

impl Serialize for JointVec {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut seq = serializer.serialize_seq(Some(self.len()))?;
        for v in self.as_slice() {
            seq.serialize_element(v)?;
        }
        seq.end()
    }
}

impl<'de> Deserialize<'de> for JointVec {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        let raw = RawJointVec::deserialize(deserializer)?;
        raw.into_joint_vec().map_err(|e| {
            serde::de::Error::invalid_length(e.len, &"at most JointVec::CAPACITY entries")
        })
    }
}

/// What the wire says a joint vector is, before the capacity check.
///
/// The decoder reads every declared element (so the rest of the body stays
/// aligned) but keeps only the first [`JointVec::CAPACITY`]; the declared
/// length is kept so the decoder can report the over-capacity vector as such
/// rather than as a generic malformed body.
#[derive(Clone, Copy)]
pub(crate) struct RawJointVec {
    declared_len: usize,
    kept: JointVec,
}

impl RawJointVec {
    pub(crate) fn into_joint_vec(self) -> Result<JointVec, CapacityError> {
        if self.declared_len > JointVec::CAPACITY {
            Err(CapacityError {
                len: self.declared_len,
                capacity: JointVec::CAPACITY,
            })
        } else {
            Ok(self.kept)
        }
    }
}

impl<'de> Deserialize<'de> for RawJointVec {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct RawVisitor;
        impl<'de> Visitor<'de> for RawVisitor {
            type Value = RawJointVec;
            fn expecting(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str("a sequence of f64")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<RawJointVec, A::Error> {
                let mut kept = JointVec::new();
                let mut declared_len = 0usize;
                // Each element consumes at least one input byte, so this loop
                // is bounded by the input length, whatever length is declared.
                while let Some(v) = seq.next_element::<f64>()? {
                    // Over capacity: drop the value but keep counting and consuming.
                    let _ = kept.push(v);
                    declared_len = declared_len.saturating_add(1);
                }
                Ok(RawJointVec { declared_len, kept })
            }
        }
        deserializer.deserialize_seq(RawVisitor)
    }
}
