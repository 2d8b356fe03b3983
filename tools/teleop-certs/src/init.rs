//! `teleop-certs init`: a rig's whole secure profile in one directory.

use std::path::PathBuf;

use protocol::keys::Rig;

use crate::Error;
use crate::files::{PUBLIC_FILE_MODE, create_dir, write_file};
use crate::pki::{CertificateAuthority, DEFAULT_SANS, LeafSpec, Validity, san};
use crate::profile::{PathStyle, Profile, ProfileFiles, QuicEndpoint};
use crate::role::{Role, ca_common_name, common_name};

/// The slave's endpoint when none is given.
pub const DEFAULT_SLAVE_ENDPOINT: &str = "quic/127.0.0.1:7447";
/// The master's endpoint (for the operator console and the master's device driver) when none
/// is given: the console port of `docs/two-host.md`.
pub const DEFAULT_MASTER_ENDPOINT: &str = "quic/127.0.0.1:7449";
/// Validity of the certificates when none is given, days.
pub const DEFAULT_DAYS: u32 = 365;

/// What [`init`] makes, and where.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct InitOptions {
    /// Rig name (validated as `protocol::keys::Rig`).
    pub rig: String,
    /// Output directory (created with mode 0700 if missing).
    pub out: PathBuf,
    /// Replace existing files instead of refusing.
    pub force: bool,
    /// Validity of the CA and the certificates, days from now.
    pub days: u32,
    /// Roles to write; must include master and slave.
    pub roles: Vec<Role>,
    /// The slave's endpoint the other peers dial.
    pub slave_endpoint: String,
    /// What the slave listens on, if not `slave_endpoint` (e.g. `quic/0.0.0.0:7447`).
    pub slave_listen: Option<String>,
    /// The master's endpoint the operator and the master's device driver dial.
    pub master_endpoint: String,
    /// What the master listens on, if not `master_endpoint`.
    pub master_listen: Option<String>,
    /// Subject alternative names of every certificate (empty: [`DEFAULT_SANS`]); a listening
    /// station's certificate also gets the host the others dial it on.
    pub sans: Vec<String>,
    /// How the configuration files name the certificate files.
    pub paths: PathStyle,
    /// For hostile tests: every role's certificate (not the CA's) expired this many days ago.
    pub expired_days_ago: Option<u32>,
}

impl InitOptions {
    /// The defaults of `teleop-certs init --rig RIG --out OUT`.
    pub fn new(rig: impl Into<String>, out: impl Into<PathBuf>) -> Self {
        Self {
            rig: rig.into(),
            out: out.into(),
            force: false,
            days: DEFAULT_DAYS,
            roles: Role::DEFAULT.to_vec(),
            slave_endpoint: DEFAULT_SLAVE_ENDPOINT.to_owned(),
            slave_listen: None,
            master_endpoint: DEFAULT_MASTER_ENDPOINT.to_owned(),
            master_listen: None,
            sans: Vec::new(),
            paths: PathStyle::Absolute,
            expired_days_ago: None,
        }
    }
}

/// What [`init`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
#[non_exhaustive]
pub struct InitReport {
    /// The rig.
    pub rig: Rig,
    /// The roles written, in [`Role::ALL`] order.
    pub roles: Vec<Role>,
    /// The files, where they are (under the output directory as given).
    pub files: ProfileFiles,
    /// Every file written, in the order written.
    pub written: Vec<PathBuf>,
}

/// Writes a test CA, per role a certificate and key signed by it, a Zenoh configuration, the
/// stations' configuration snippets and a README, as [`InitOptions`] says.
///
/// Nothing is written if any input is invalid, or, without `force`, if any of the files
/// exists (the error names it).
///
/// ```
/// use teleop_certs::{InitOptions, Role, init};
/// let dir = tempfile::tempdir().unwrap();
/// let report = init(&InitOptions::new("bench", dir.path().join("certs"))).unwrap();
/// assert!(report.files.key(Role::Master).exists());
/// assert!(init(&InitOptions::new("bench", dir.path().join("certs"))).is_err());
/// ```
pub fn init(opts: &InitOptions) -> Result<InitReport, Error> {
    let rig = Rig::new(&opts.rig).map_err(|source| Error::Rig {
        name: opts.rig.clone(),
        source,
    })?;
    let roles: Vec<Role> = Role::ALL
        .iter()
        .copied()
        .filter(|r| opts.roles.contains(r))
        .collect();
    for needed in [Role::Master, Role::Slave] {
        if !roles.contains(&needed) {
            return Err(Error::MissingRole {
                missing: needed,
                given: opts
                    .roles
                    .iter()
                    .map(|r| r.as_str())
                    .collect::<Vec<_>>()
                    .join(","),
            });
        }
    }
    let slave_connect = QuicEndpoint::parse(&opts.slave_endpoint)?;
    if slave_connect.is_unspecified() {
        return Err(Error::Endpoint {
            endpoint: opts.slave_endpoint.clone(),
            why: "the others cannot dial a wildcard address: give the slave's address here and \
                  the wildcard with --slave-listen"
                .into(),
        });
    }
    let slave_listen = match &opts.slave_listen {
        Some(e) => QuicEndpoint::parse(e)?,
        None => slave_connect.clone(),
    };
    let master_connect = QuicEndpoint::parse(&opts.master_endpoint)?;
    if master_connect.is_unspecified() {
        return Err(Error::Endpoint {
            endpoint: opts.master_endpoint.clone(),
            why: "the others cannot dial a wildcard address: give the master's address here and \
                  the wildcard with --master-listen"
                .into(),
        });
    }
    let master_listen = match &opts.master_listen {
        Some(e) => QuicEndpoint::parse(e)?,
        None => master_connect.clone(),
    };
    let sans: Vec<String> = if opts.sans.is_empty() {
        DEFAULT_SANS.iter().map(|s| (*s).to_owned()).collect()
    } else {
        opts.sans.clone()
    };
    for s in &sans {
        san(s)?;
    }
    if opts.days == 0 {
        return Err(Error::Validity {
            why: "--days must be at least 1".into(),
        });
    }

    let files = ProfileFiles::new(&opts.out);
    let mut targets = vec![files.ca_cert(), files.ca_key()];
    for role in &roles {
        targets.extend([
            files.cert(*role),
            files.key(*role),
            files.zenoh_config(*role),
        ]);
        if role.station().is_some() {
            targets.push(files.station_config(*role));
        }
    }
    targets.push(files.readme());
    if !opts.force {
        let existing: Vec<&PathBuf> = targets.iter().filter(|p| p.exists()).collect();
        if let Some(first) = existing.first() {
            return Err(Error::Exists {
                path: (*first).clone(),
                more: existing.len() - 1,
            });
        }
    }

    // Everything is generated before the first file is written.
    let validity = Validity::days_from_now(opts.days);
    let leaf_validity = opts
        .expired_days_ago
        .map_or(validity, Validity::expired_days_ago);
    let ca = CertificateAuthority::generate(&ca_common_name(&rig), validity)?;
    create_dir(&opts.out)?;
    let named = match opts.paths {
        PathStyle::Absolute => ProfileFiles::new(
            opts.out
                .canonicalize()
                .map_err(Error::io("resolving", &opts.out))?,
        ),
        PathStyle::Relative => files.clone(),
    };
    let profile = Profile {
        rig: &rig,
        roles: &roles,
        slave_connect: &slave_connect,
        slave_listen: &slave_listen,
        master_connect: &master_connect,
        master_listen: &master_listen,
        named,
        style: opts.paths,
        days: opts.days,
    };
    let mut leaves = Vec::new();
    for role in &roles {
        let mut spec = LeafSpec::new(common_name(&rig, *role), leaf_validity);
        spec.subject_alt_names.clone_from(&sans);
        if let Some(host) = profile.dialled_host(*role) {
            if !spec.subject_alt_names.iter().any(|s| s == host) {
                spec.subject_alt_names.push(host.to_owned());
            }
        }
        leaves.push((*role, ca.issue(&spec)?));
    }
    let mut texts = Vec::new();
    for role in &roles {
        texts.push((files.zenoh_config(*role), profile.zenoh_config(*role)?));
        if let Some(toml) = profile.station_config(*role)? {
            texts.push((files.station_config(*role), toml));
        }
    }
    texts.push((files.readme(), profile.readme()?));

    let mut written = Vec::new();
    let (c, k) = ca.write(&opts.out, "ca", opts.force)?;
    written.extend([c, k]);
    for (role, leaf) in &leaves {
        let (c, k) = leaf.write(&opts.out, role.as_str(), opts.force)?;
        written.extend([c, k]);
    }
    for (path, text) in texts {
        write_file(&path, text.as_bytes(), PUBLIC_FILE_MODE, opts.force)?;
        written.push(path);
    }
    Ok(InitReport {
        rig,
        roles,
        files,
        written,
    })
}
