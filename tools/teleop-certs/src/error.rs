//! The one error type of the library.

use std::path::PathBuf;

use crate::Role;

/// Why a CA, a certificate or a profile could not be made or written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The rig name is not a valid key chunk (`protocol::keys::Rig`).
    #[error("invalid rig name {name:?}")]
    Rig {
        /// The name given.
        name: String,
        /// Why `protocol::keys::Rig` rejected it.
        #[source]
        source: protocol::keys::RigError,
    },
    /// A role the profile cannot do without is missing from the list.
    #[error("the roles must include {missing} (got: {given}); the secure pair needs both stations")]
    MissingRole {
        /// The role missing.
        missing: Role,
        /// The roles given, comma-separated.
        given: String,
    },
    /// An endpoint is not `quic/HOST:PORT`.
    #[error("endpoint {endpoint:?}: {why}")]
    Endpoint {
        /// The endpoint given.
        endpoint: String,
        /// What is wrong with it.
        why: String,
    },
    /// A subject alternative name is neither an IP address nor a DNS name.
    #[error("subject alternative name {name:?}: {why}")]
    SubjectAltName {
        /// The name given.
        name: String,
        /// What is wrong with it.
        why: String,
    },
    /// A validity period is empty or out of range.
    #[error("validity: {why}")]
    Validity {
        /// What is wrong.
        why: String,
    },
    /// rcgen could not build or sign a certificate or key.
    #[error("generating {what}")]
    Generate {
        /// The certificate or key.
        what: String,
        /// rcgen's error.
        #[source]
        source: rcgen::Error,
    },
    /// A file or directory could not be read or written.
    #[error("{action} {}", path.display())]
    Io {
        /// What was being done ("writing", "creating directory", ...).
        action: &'static str,
        /// The file or directory.
        path: PathBuf,
        /// The system's error.
        #[source]
        source: std::io::Error,
    },
    /// A file to be written exists and overwriting was not asked for.
    #[error(
        "{} already exists{}: refusing to overwrite keys, certificates or configs (nothing was written); pass --force to replace them",
        path.display(),
        if *more == 0 { String::new() } else { format!(" (and {more} more of the files to write)") }
    )]
    Exists {
        /// The first such file.
        path: PathBuf,
        /// How many more of the files to write exist.
        more: usize,
    },
    /// A path cannot be written into a Zenoh configuration (not UTF-8).
    #[error("path {} is not valid UTF-8, which a zenoh config file cannot name", path.display())]
    NonUtf8Path {
        /// The path.
        path: PathBuf,
    },
}

impl Error {
    pub(crate) fn io(
        action: &'static str,
        path: impl Into<PathBuf>,
    ) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Error::Io {
            action,
            path,
            source,
        }
    }

    pub(crate) fn generate(what: impl Into<String>) -> impl FnOnce(rcgen::Error) -> Self {
        let what = what.into();
        move |source| Error::Generate { what, source }
    }
}
