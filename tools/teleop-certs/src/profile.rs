//! The files of a rig's secure profile besides the certificates: each role's Zenoh JSON5
//! configuration, the stations' TOML snippets and the README.

use std::path::{Path, PathBuf};

use protocol::keys::Rig;
use serde_json::json;

use crate::json5::{self, Entry};
use crate::role::{Role, common_name};
use crate::{Error, access_control};

/// `transport/link/rx/max_message_size` of the generated configurations, bytes.
///
/// The largest message of the protocol is [`protocol::MAX_MESSAGE_LEN`] (256) bytes of
/// payload; its key is at most 97 bytes (`teleop/<64-byte rig>/master/device/joint_state`)
/// and zenoh's network and data headers with their extensions (timestamp, QoS, source
/// info) stay under 100 bytes, so no message of this stack reaches 512 bytes, declarations
/// and liveliness included. 4096 is 16 times the payload bound, 8 times that estimate.
pub const MAX_MESSAGE_SIZE: usize = 16 * protocol::MAX_MESSAGE_LEN;

/// `[rt] fifo_priority` of the generated station configs: the control threads on SCHED_FIFO,
/// above every thread of zenoh and the host's own at normal priority. Measured: with it, a
/// flood at full speed from the same 2-core host leaves the slave's loop lateness p99 where
/// it was without a flood (`docs/bench/2026-12-23-flood-apart.md`).
pub const FIFO_PRIORITY: u8 = 80;

/// How the configuration files name the certificate and key files.
///
/// Zenoh opens them as given (the loader of `zenoh-link-commons` 1.10.2 `src/quic/utils.rs`,
/// as `zenoh-link-tls`'s: `tokio::fs::read(path)`,
/// `File::open(path)`), i.e. a relative path is relative to the **current directory of the
/// process** that opens the session, not to the configuration file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[non_exhaustive]
pub enum PathStyle {
    /// The absolute path of the output directory (the default): the stations may be started
    /// from anywhere, the directory must stay where it is.
    #[default]
    Absolute,
    /// The output directory exactly as given (relative to the directory `init` ran in): the
    /// directory can be moved together with a working directory it is relative to, and the
    /// stations must be started from that directory.
    Relative,
}

/// A `quic/HOST:PORT` endpoint.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct QuicEndpoint {
    text: String,
    host: String,
}

impl QuicEndpoint {
    /// Parses `quic/HOST:PORT` (HOST a name, an IPv4 address or `[IPv6]`; PORT 1-65535).
    ///
    /// ```
    /// use teleop_certs::QuicEndpoint;
    /// let e = QuicEndpoint::parse("quic/[::1]:7447").unwrap();
    /// assert_eq!((e.as_str(), e.host()), ("quic/[::1]:7447", "::1"));
    /// assert!(QuicEndpoint::parse("tcp/127.0.0.1:7447").is_err());
    /// ```
    pub fn parse(text: &str) -> Result<Self, Error> {
        let bad = |why: &str| Error::Endpoint {
            endpoint: text.to_owned(),
            why: why.to_owned(),
        };
        let Some(address) = text.strip_prefix("quic/") else {
            return Err(bad(
                "the secure profile uses QUIC (TLS 1.3) only: write it as quic/HOST:PORT, e.g. quic/10.0.0.2:7447 \
                 (not tls/: zenoh 1.10.2's TLS-over-TCP link is unsound, eclipse-zenoh/zenoh#2557)",
            ));
        };
        if address.contains(['?', '#', ',', '/']) || address.chars().any(char::is_whitespace) {
            return Err(bad(
                "expected quic/HOST:PORT with no metadata or configuration part",
            ));
        }
        let Some((host, port)) = address.rsplit_once(':') else {
            return Err(bad("missing :PORT"));
        };
        if !matches!(port.parse::<u16>(), Ok(p) if p > 0) {
            return Err(bad("the port must be a number from 1 to 65535"));
        }
        let host = match host.strip_prefix('[') {
            Some(v6) => v6
                .strip_suffix(']')
                .filter(|h| h.parse::<std::net::Ipv6Addr>().is_ok())
                .ok_or_else(|| bad("an IPv6 host is written [ADDRESS]"))?,
            None if host.contains(':') => return Err(bad("an IPv6 host is written [ADDRESS]")),
            None => host,
        };
        if host.is_empty() {
            return Err(bad("missing HOST"));
        }
        Ok(Self {
            text: text.to_owned(),
            host: host.to_owned(),
        })
    }

    /// The endpoint as written.
    #[must_use]
    pub fn as_str(&self) -> &str {
        &self.text
    }

    /// The host part (without IPv6 brackets).
    #[must_use]
    pub fn host(&self) -> &str {
        &self.host
    }

    /// Whether the host is a wildcard address (`0.0.0.0`, `::`), which nobody dials.
    pub(crate) fn is_unspecified(&self) -> bool {
        self.host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_unspecified())
    }
}

/// The names of a profile's files in its directory.
///
/// ```
/// use teleop_certs::{ProfileFiles, Role};
/// let f = ProfileFiles::new("certs");
/// assert_eq!(f.key(Role::Operator), std::path::Path::new("certs/operator-key.pem"));
/// assert_eq!(f.zenoh_config(Role::Slave), std::path::Path::new("certs/slave.json5"));
/// ```
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ProfileFiles {
    dir: PathBuf,
}

impl ProfileFiles {
    /// The files of the profile in `dir`.
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        Self { dir: dir.into() }
    }

    /// The directory.
    #[must_use]
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// `ca.pem`: the test CA's certificate.
    #[must_use]
    pub fn ca_cert(&self) -> PathBuf {
        self.dir.join("ca.pem")
    }

    /// `ca-key.pem`: the test CA's private key.
    #[must_use]
    pub fn ca_key(&self) -> PathBuf {
        self.dir.join("ca-key.pem")
    }

    /// `<role>.pem`: the role's certificate.
    #[must_use]
    pub fn cert(&self, role: Role) -> PathBuf {
        self.dir.join(format!("{role}.pem"))
    }

    /// `<role>-key.pem`: the role's private key.
    #[must_use]
    pub fn key(&self, role: Role) -> PathBuf {
        self.dir.join(format!("{role}-key.pem"))
    }

    /// `<role>.json5`: the role's Zenoh configuration.
    #[must_use]
    pub fn zenoh_config(&self, role: Role) -> PathBuf {
        self.dir.join(format!("{role}.json5"))
    }

    /// `<role>-station.toml`: the station configuration snippet (master and slave only).
    #[must_use]
    pub fn station_config(&self, role: Role) -> PathBuf {
        self.dir.join(format!("{role}-station.toml"))
    }

    /// `README.txt`.
    #[must_use]
    pub fn readme(&self) -> PathBuf {
        self.dir.join("README.txt")
    }
}

/// Everything the text files of a profile depend on.
pub(crate) struct Profile<'a> {
    pub rig: &'a Rig,
    pub roles: &'a [Role],
    /// The slave's address the others dial, and what it listens on.
    pub slave_connect: &'a QuicEndpoint,
    pub slave_listen: &'a QuicEndpoint,
    /// The master's address for the operator and the master's device driver, and what it
    /// listens on.
    pub master_connect: &'a QuicEndpoint,
    pub master_listen: &'a QuicEndpoint,
    /// The files as the configuration files name them (see [`PathStyle`]).
    pub named: ProfileFiles,
    pub style: PathStyle,
    pub days: u32,
}

fn path_str(p: &Path) -> Result<String, Error> {
    p.to_str()
        .map(str::to_owned)
        .ok_or_else(|| Error::NonUtf8Path { path: p.to_owned() })
}

impl Profile<'_> {
    fn has(&self, role: Role) -> bool {
        self.roles.contains(&role)
    }

    /// Whether anybody dials the master (the operator or the master's device driver).
    fn master_listens(&self) -> bool {
        self.has(Role::Operator) || self.has(Role::MasterDevice)
    }

    fn listens_on(&self, role: Role) -> Option<&QuicEndpoint> {
        match role {
            Role::Slave => Some(self.slave_listen),
            Role::Master if self.master_listens() => Some(self.master_listen),
            _ => None,
        }
    }

    fn connects_to(&self, role: Role) -> Vec<&QuicEndpoint> {
        match role {
            Role::Master | Role::SlaveRobot => vec![self.slave_connect],
            Role::Operator => vec![self.slave_connect, self.master_connect],
            Role::MasterDevice => vec![self.master_connect],
            Role::Slave => vec![],
        }
    }

    /// The roles `role` has a session with.
    fn peers_of(&self, role: Role) -> Vec<Role> {
        let all: &[Role] = match role {
            Role::Slave => &[Role::Master, Role::Operator, Role::SlaveRobot],
            Role::Master => &[Role::Slave, Role::Operator, Role::MasterDevice],
            Role::Operator => &[Role::Master, Role::Slave],
            Role::MasterDevice => &[Role::Master],
            Role::SlaveRobot => &[Role::Slave],
        };
        all.iter().copied().filter(|r| self.has(*r)).collect()
    }

    /// The names a role's certificate is valid for, besides the `--san` ones: the address
    /// others dial it on, if it listens.
    pub(crate) fn dialled_host(&self, role: Role) -> Option<&str> {
        let e = match role {
            Role::Slave => self.slave_connect,
            Role::Master if self.master_listens() => self.master_connect,
            _ => return None,
        };
        (!e.is_unspecified()).then(|| e.host())
    }

    /// `DIR/<role>.json5`.
    pub(crate) fn zenoh_config(&self, role: Role) -> Result<String, Error> {
        let f = &self.named;
        let cn = common_name(self.rig, role);
        let listen: Vec<&str> = self
            .listens_on(role)
            .map(QuicEndpoint::as_str)
            .into_iter()
            .collect();
        let connect: Vec<&str> = self.connects_to(role).iter().map(|e| e.as_str()).collect();
        let peers = self.peers_of(role);
        let peer_names: Vec<&str> = peers.iter().map(|r| r.as_str()).collect();
        let max_sessions = peers.len() + 1;
        let incoming = peers
            .iter()
            .filter(|p| {
                self.connects_to(**p)
                    .iter()
                    .any(|e| Some(*e) == self.connect_target(role))
            })
            .count();
        let accept_pending = if listen.is_empty() { 1 } else { incoming + 1 };
        let paths = match self.style {
            PathStyle::Absolute => "absolute paths of the output directory",
            PathStyle::Relative => {
                "paths relative to the directory teleop-certs init ran in:\nstart this peer from there"
            }
        };
        let header = format!(
            "Zenoh 1.10.2 configuration of the {role} of rig {rig:?}: secure profile (QUIC with\n\
             mutual TLS, access control), written by teleop-certs {version}.\n\
             This peer's certificate: {cert} (common name {cn}).\n\
             Zenoh opens the certificate and key files below relative to the current directory\n\
             of the process, not to this file. Here they are {paths}.\n\
             Needs zenoh built with the `transport_quic` feature.",
            rig = self.rig.as_str(),
            version = env!("CARGO_PKG_VERSION"),
            cert = path_str(&f.cert(role))?,
        );
        let tls = vec![
            Entry::new("root_ca_certificate", json!(path_str(&f.ca_cert())?))
                .comment("The test CA: the only one trusted, for both directions."),
            Entry::new("listen_certificate", json!(path_str(&f.cert(role))?)).comment(
                "One certificate per role, valid as server and client: every peer has both halves, so a\n\
                 `--listen`/`--connect` given on the command line works with QUIC too.",
            ),
            Entry::new("listen_private_key", json!(path_str(&f.key(role))?)),
            Entry::new("connect_certificate", json!(path_str(&f.cert(role))?)),
            Entry::new("connect_private_key", json!(path_str(&f.key(role))?)),
            Entry::new("enable_mtls", json!(true)).comment(
                "Mutual TLS: a listener accepts only clients with a certificate from the CA above; their\n\
                 common name is the ACL subject.",
            ),
            Entry::new("verify_name_on_connect", json!(true)).comment(
                "The certificate of the peer dialled must be valid for the host dialled (its SANs).",
            ),
            Entry::new("close_link_on_expiration", json!(false)).comment(
                "Off: with it on, zenoh 1.10.2 panics a link task (`handle should be set`,\n\
                 zenoh-link-commons src/tls.rs) whenever a QUIC link is closed twice, as when a peer\n\
                 leaves. An expired certificate is still refused at every handshake; a link made\n\
                 before the expiry stays up until it closes: rotate before then (SECURITY.md).",
            ),
        ];
        let body = vec![
            Entry::new("mode", json!("peer")),
            Entry::new("listen", vec![Entry::new("endpoints", json!(listen))]).comment(
                &match role {
                    Role::Slave => "The slave listens (the robot's host is the fixed end, docs/two-host.md).".to_owned(),
                    Role::Master if !listen.is_empty() => {
                        "The master listens for the operator console and its device driver.".to_owned()
                    }
                    _ => "Listens on nothing: it dials the stations.".to_owned(),
                },
            ),
            Entry::new("connect", vec![Entry::new("endpoints", json!(connect))]),
            Entry::new(
                "scouting",
                vec![
                    Entry::new("multicast", vec![Entry::new("enabled", json!(false))]),
                    Entry::new("gossip", vec![Entry::new("enabled", json!(false))]),
                ],
            )
            .comment(
                "Peers meet only through the endpoints above: no multicast discovery, and no gossip that\n\
                 would teach a peer other peers' addresses.",
            ),
            Entry::new(
                "transport",
                vec![
                    Entry::new(
                        "unicast",
                        vec![
                            Entry::new("max_sessions", json!(max_sessions)).comment(&format!(
                                "Sessions with: {}; plus one for a reconnection while the old session's\n\
                                 lease runs out.",
                                if peer_names.is_empty() { "nobody".to_owned() } else { peer_names.join(", ") }
                            )),
                            Entry::new("accept_pending", json!(accept_pending)).comment(
                                if listen.is_empty() {
                                    "Handshakes in progress at once: nobody dials this peer."
                                } else {
                                    "Handshakes in progress at once: one per peer that dials this one, plus one."
                                },
                            ),
                        ],
                    ),
                    Entry::new(
                        "link",
                        vec![
                            Entry::new("protocols", json!(["quic"]))
                                .comment(
                                    "QUIC only (TLS 1.3 inside): no TCP, UDP or TLS-over-TCP session can be opened or\n\
                                     accepted. Not tls/: zenoh-link-tls 1.10.2 reads and writes one rustls stream from\n\
                                     two tasks at once (eclipse-zenoh/zenoh#2557).",
                                ),
                            Entry::new(
                                "rx",
                                vec![Entry::new("max_message_size", json!(MAX_MESSAGE_SIZE)).comment(
                                    &format!(
                                        "{MAX_MESSAGE_SIZE} bytes (zenoh's default: 1 GiB). The largest message of the protocol is\n\
                                         protocol::MAX_MESSAGE_LEN = {} bytes of payload; with its key (at most 97 bytes) and\n\
                                         zenoh's headers (under 100 bytes) none reaches 512 bytes, so this leaves a margin of 8.\n\
                                         Zenoh drops, without closing the session, a fragmented message that would reassemble\n\
                                         to more than this; an unfragmented one is bounded by rx/buffer_size (64 KiB) anyway.",
                                        protocol::MAX_MESSAGE_LEN
                                    ),
                                )],
                            ),
                            Entry::new("tls", tls),
                        ],
                    ),
                ],
            ),
            Entry::new("access_control", access_control(self.rig, self.roles)).comment(
                "Who may do what on this rig's keys, by certificate common name (subject = the remote\n\
                 peer of a session; ingress = what it sends us, egress = what we send it). Every peer\n\
                 carries the same rules: in peer-to-peer mode a peer without them would be a way around.",
            ),
        ];
        Ok(json5::write(&header, &body))
    }

    /// Which endpoint of `role` others dial (for counting incoming sessions).
    fn connect_target(&self, role: Role) -> Option<&QuicEndpoint> {
        match role {
            Role::Slave => Some(self.slave_connect),
            Role::Master if self.master_listens() => Some(self.master_connect),
            _ => None,
        }
    }

    /// `DIR/<role>-station.toml` for the two stations.
    pub(crate) fn station_config(&self, role: Role) -> Result<Option<String>, Error> {
        let (binary, external) = match role {
            Role::Master => (
                "master-station",
                self.has(Role::MasterDevice)
                    .then_some("# device = \"external\"   # uncomment to drive the master-device driver's device\n"),
            ),
            Role::Slave => (
                "slave-station",
                self.has(Role::SlaveRobot)
                    .then_some("# robot = \"external\"    # uncomment to drive the slave-robot driver's robot\n"),
            ),
            _ => return Ok(None),
        };
        let zenoh = path_str(&self.named.zenoh_config(role))?;
        let this = path_str(&self.named.station_config(role))?;
        Ok(Some(format!(
            "# {binary} configuration for rig {rig:?}, secure profile, written by teleop-certs {version}.\n\
             # Every field not set here keeps its default ({binary} --print-default-config).\n\
             # The station config has no field for a zenoh config file: pass the QUIC/TLS and access-control\n\
             # settings with --config:\n\
             #   {binary} --station-config {this_q} --config {zenoh_q}\n\
             rig = {rig_toml}\n{external}\n\
             [rt]\n\
             # The control thread on SCHED_FIFO priority 80 (of 1..=99), as a lab deployment runs it: so\n\
             # it keeps its 1 kHz timing while the host is busy, a flood of the rig's keys included\n\
             # (docs/bench/2026-12-23-flood-apart.md). Needs root, CAP_SYS_NICE or RLIMIT_RTPRIO >= 80;\n\
             # refused, the station logs `WARN real-time setting refused` and runs on normal\n\
             # scheduling. Delete the line for normal scheduling.\n\
             fifo_priority = {FIFO_PRIORITY}\n",
            rig = self.rig.as_str(),
            version = env!("CARGO_PKG_VERSION"),
            this_q = crate::files::shell_word(&this),
            zenoh_q = crate::files::shell_word(&zenoh),
            rig_toml = toml::Value::String(self.rig.as_str().to_owned()),
            external = external.unwrap_or(""),
        )))
    }

    /// `DIR/README.txt`.
    pub(crate) fn readme(&self) -> Result<String, Error> {
        let f = &self.named;
        let q = |p: PathBuf| path_str(&p).map(|s| crate::files::shell_word(&s));
        let mut files = vec![
            (
                "ca.pem".to_owned(),
                format!("the test CA's certificate ({}); every peer trusts it", crate::ca_common_name(self.rig)),
            ),
            (
                "ca-key.pem".to_owned(),
                "the test CA's private key (0600): only to issue more certificates; keep it off the station hosts".to_owned(),
            ),
        ];
        for role in self.roles {
            files.push((
                format!("{role}.pem, {role}-key.pem"),
                format!(
                    "certificate (CN {}) and private key (0600) of the {}",
                    common_name(self.rig, *role),
                    describe(*role)
                ),
            ));
            files.push((
                format!("{role}.json5"),
                format!("zenoh config of the {role}: QUIC only, mutual TLS, access control"),
            ));
            if role.station().is_some() {
                files.push((
                    format!("{role}-station.toml"),
                    format!("{role}-station config (the rig); give it with --station-config, {role}.json5 with --config"),
                ));
            }
        }
        let width = files.iter().map(|(n, _)| n.len()).max().unwrap_or(0);
        let mut text = format!(
            "Secure deployment profile of rig {rig:?}, written by teleop-certs {version}.\n\
             A TEST certificate authority and certificates valid for {days} day(s): for a lab rig, not a\n\
             production PKI. The .json5 configs name the certificate and key files by {style}.\n\n\
             Files\n",
            rig = self.rig.as_str(),
            version = env!("CARGO_PKG_VERSION"),
            days = self.days,
            style = match self.style {
                PathStyle::Absolute => "absolute path",
                PathStyle::Relative =>
                    "paths relative to the\ndirectory init ran in (start the peers from there)",
            },
        );
        for (name, what) in &files {
            text.push_str(&format!("  {name:width$}  {what}\n"));
        }
        text.push_str(&format!(
            "\nStart the secure pair (from the workspace root; zenoh must be built with `transport_quic`):\n\n\
             \x20 target/release/slave-station --station-config {ss} --config {sz}\n\
             \x20 target/release/master-station --station-config {ms} --config {mz}\n\n\
             The slave listens on {sl} and the master dials it at {sc}",
            ss = q(f.station_config(Role::Slave))?,
            sz = q(f.zenoh_config(Role::Slave))?,
            ms = q(f.station_config(Role::Master))?,
            mz = q(f.zenoh_config(Role::Master))?,
            sl = self.slave_listen.as_str(),
            sc = self.slave_connect.as_str(),
        ));
        if self.master_listens() {
            text.push_str(&format!(
                ";\nthe master listens on {} for the operator console and its device driver.\n",
                self.master_listen.as_str()
            ));
        } else {
            text.push_str(".\n");
        }
        if self.has(Role::Operator) {
            text.push_str(&format!(
                "\nOperator console (dials both stations):\n\n  target/release/teleop-ctl --config {} watch\n",
                q(f.zenoh_config(Role::Operator))?
            ));
        }
        text.push_str(
            "\nDo not add --listen/--connect with tcp/ or udp/ endpoints: the configs allow QUIC only.\n\
             To start over, run teleop-certs init again with --force (it replaces every file above).\n",
        );
        Ok(text)
    }
}

fn describe(role: Role) -> &'static str {
    match role {
        Role::Master => "master station",
        Role::Slave => "slave station",
        Role::Operator => "operator console (teleop-ctl)",
        Role::MasterDevice => "master's device driver",
        Role::SlaveRobot => "slave's robot driver",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_that_are_and_are_not_quic() {
        for ok in ["quic/127.0.0.1:7447", "quic/slave-host:1", "quic/[::]:7447"] {
            assert!(QuicEndpoint::parse(ok).is_ok(), "{ok}");
        }
        for bad in [
            "tcp/127.0.0.1:7447",
            "quic/127.0.0.1",
            "quic/127.0.0.1:0",
            "quic/:7447",
            "quic/::1:7447",
            "quic/127.0.0.1:7447?iface=lo",
            "quic/127.0.0.1:70000",
        ] {
            assert!(
                matches!(QuicEndpoint::parse(bad), Err(Error::Endpoint { .. })),
                "{bad}"
            );
        }
        assert!(
            QuicEndpoint::parse("quic/0.0.0.0:7447")
                .expect("ok")
                .is_unspecified()
        );
    }
}
