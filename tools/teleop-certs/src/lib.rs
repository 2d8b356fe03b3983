//! The secure deployment profile of a teleoperation rig (issue 10): a test certificate
//! authority, per-role TLS certificates and keys, and the matching Zenoh 1.10.2 configuration
//! (QUIC only with mutual TLS, access control by certificate common name) and station
//! configuration snippets.
//!
//! The `teleop-certs` binary is [`init`] on the command line. The rest is for other crates'
//! tests: [`CertificateAuthority`] and [`LeafSpec`] make the certificates hostile tests need
//! (another CA's, an expired one, a wrong common name), [`access_control`] the rules.
//!
//! ```
//! use protocol::keys::Rig;
//! use teleop_certs::{Role, common_name};
//! let rig = Rig::new("bench").unwrap();
//! assert_eq!(common_name(&rig, Role::Slave), "teleop-bench-slave");
//! ```

mod acl;
mod error;
mod files;
mod init;
mod json5;
mod pki;
mod profile;
mod role;

pub use crate::acl::{Subject, access_control, access_control_with};
pub use crate::error::Error;
pub use crate::files::{DIR_MODE, PRIVATE_KEY_MODE, PUBLIC_FILE_MODE};
pub use crate::init::{
    DEFAULT_DAYS, DEFAULT_MASTER_ENDPOINT, DEFAULT_SLAVE_ENDPOINT, InitOptions, InitReport, init,
};
pub use crate::pki::{CertificateAuthority, DEFAULT_SANS, IssuedCert, LeafSpec, Validity};
pub use crate::profile::{FIFO_PRIORITY, MAX_MESSAGE_SIZE, PathStyle, ProfileFiles, QuicEndpoint};
pub use crate::role::{
    Permissions, Role, UnknownRole, ca_common_name, common_name, liveliness_key,
};
