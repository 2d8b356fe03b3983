//! Zenoh session set-up shared by the stations: one flattened set of network flags
//! ([`NetArgs`]) turned into a [`zenoh::Config`] with errors instead of panics.
//!
//! The flags follow zenoh's own `examples/src/lib.rs` `CommonArgs` (config file, `--mode`,
//! `-e/--connect`, `-l/--listen`, `--cfg KEY:VALUE`), with one deliberate difference:
//! **multicast scouting is off by default**. Two stations on one machine (and the integration
//! tests running several pairs side by side) must only find each other through the endpoints
//! they are given, never through a stray peer on the LAN. Pass `--multicast-scouting` to turn
//! it back on; `--no-multicast-scouting` is accepted and is the default.
//!
//! ```
//! use clap::Parser;
//! use station_runtime::net::NetArgs;
//!
//! #[derive(Parser)]
//! struct Cli {
//!     #[command(flatten)]
//!     net: NetArgs,
//! }
//! let cli = Cli::parse_from(["x", "--listen", "tcp/127.0.0.1:0", "--mode", "peer"]);
//! let config = cli.net.zenoh_config().unwrap();
//! assert!(config.to_string().contains("127.0.0.1"));
//! assert!(Cli::try_parse_from(["x", "--mode", "satellite"]).is_err());
//! ```

use std::path::PathBuf;

use zenoh::Config;

/// Why a Zenoh configuration or session could not be set up.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NetError {
    /// The `--config` JSON5 file could not be read or parsed.
    #[error("zenoh config file {path}: {reason}")]
    ConfigFile {
        /// The file given.
        path: PathBuf,
        /// Zenoh's explanation.
        reason: String,
    },
    /// A configuration key could not be set to the value given.
    #[error("zenoh config `{key}` = {value}: {reason}")]
    ConfigValue {
        /// Config path, e.g. `connect/endpoints`.
        key: String,
        /// The JSON5 value.
        value: String,
        /// Zenoh's explanation.
        reason: String,
    },
    /// A `--cfg` argument is not `KEY:VALUE`.
    #[error("`--cfg {0}`: expected KEY:VALUE")]
    CfgSyntax(String),
    /// The session could not be opened (e.g. a `--listen` port is taken, an endpoint is
    /// malformed).
    #[error("could not open the zenoh session: {0}")]
    Open(String),
    /// `--require-secure` (or `require_secure` in the station config) and the zenoh
    /// configuration is not the secure profile; each entry names what is missing.
    #[error(
        "refusing to start: the secure profile is required (--require-secure) but {}; \
         `teleop-certs init` writes a configuration that has all of it (see SECURITY.md)",
        .0.join("; ")
    )]
    Insecure(Vec<String>),
    /// A publisher, subscriber or token could not be declared.
    #[error("could not declare {what} on `{key}`: {reason}")]
    Declare {
        /// Publisher, subscriber, liveliness token...
        what: &'static str,
        /// Key expression.
        key: String,
        /// Zenoh's explanation.
        reason: String,
    },
}

/// Zenoh session mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Mode {
    /// Peer-to-peer (the default).
    Peer,
    /// Client of a router or peer.
    Client,
    /// Router.
    Router,
}

impl Mode {
    /// The name zenoh's config uses.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Peer => "peer",
            Self::Client => "client",
            Self::Router => "router",
        }
    }
}

/// Zenoh unicast transport.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Transport {
    /// Zenoh's default: a `put` queues the message for zenoh's transmission thread, with
    /// per-priority queues (QoS) and batching.
    Default,
    /// Zenoh's LowLatency transport: a `put` writes to the link from the calling thread (one
    /// thread hand-over less per message); no priority queues (`transport/unicast/qos` off, as
    /// zenoh requires) and no fragmentation (every message must fit one batch; ours are
    /// < 300 B). Used only when both ends of a link ask for it, otherwise the default.
    LowLatency,
}

impl Transport {
    /// The name of the command-line value.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Default => "default",
            Self::LowLatency => "low-latency",
        }
    }
}

/// Network flags shared by every station binary (`#[command(flatten)]`).
#[derive(Debug, Clone, Default, PartialEq, Eq, clap::Args)]
pub struct NetArgs {
    /// A zenoh JSON5 configuration file (applied first; the flags below override it).
    #[arg(long = "config", value_name = "FILE.json5")]
    pub config: Option<PathBuf>,
    /// Zenoh session mode [default: peer, or the config file's].
    #[arg(long, value_enum)]
    pub mode: Option<Mode>,
    /// Endpoint to connect to, e.g. `tcp/127.0.0.1:7447` (repeatable).
    #[arg(short = 'e', long = "connect", value_name = "ENDPOINT")]
    pub connect: Vec<String>,
    /// Endpoint to listen on, e.g. `tcp/127.0.0.1:7447` (repeatable).
    #[arg(short = 'l', long = "listen", value_name = "ENDPOINT")]
    pub listen: Vec<String>,
    /// Enable zenoh's multicast scouting (off by default: peers only meet through the
    /// endpoints given).
    #[arg(long, overrides_with = "no_multicast_scouting")]
    pub multicast_scouting: bool,
    /// Disable multicast scouting (the default; accepted for symmetry with zenoh's examples).
    #[arg(long, overrides_with = "multicast_scouting")]
    pub no_multicast_scouting: bool,
    /// Zenoh unicast transport [stations' default: low-latency; other tools: zenoh's default]
    /// (see `docs/stations.md#benchmarks`). Applied after the config file.
    #[arg(long, value_enum)]
    pub transport: Option<Transport>,
    /// The longest round trip the link is expected to have, ms [default: 25]: the session
    /// handshake must fit in zenoh's open timeout, set from it (see [`recovery_defaults`]).
    /// Raise it for long links (satellite: 700).
    #[arg(long, value_name = "MS")]
    pub link_rtt_ms: Option<u32>,
    /// Any other zenoh config change as `KEY:VALUE` (VALUE in JSON5), e.g.
    /// `--cfg 'transport/unicast/open_timeout:5000'` (repeatable).
    #[arg(long, value_name = "KEY:VALUE")]
    pub cfg: Vec<String>,
    /// Refuse to start unless the session is the secure profile: QUIC only, with mutual
    /// authentication, access control on with `deny` by default, scouting and gossip off
    /// (see [`secure_profile_gaps`]; `teleop-certs init` writes such a configuration).
    #[arg(long)]
    pub require_secure: bool,
}

/// What the zenoh configuration `config` lacks to be the secure profile, one entry per gap
/// (empty: it is). The profile: every endpoint (at least one) on `quic/` (QUIC, whose TLS 1.3
/// zenoh configures under `transport/link/tls`; not `tls/`, see the gap it names);
/// `transport/link/protocols` exactly `["quic"]`; `transport/link/tls/enable_mtls` true with a
/// root CA, the certificate and key for listening when listening and for connecting when
/// connecting, and `verify_name_on_connect` true when connecting; `access_control` enabled
/// with `default_permission: "deny"`; multicast scouting and gossip off.
#[must_use]
pub fn secure_profile_gaps(config: &Config) -> Vec<String> {
    let get = |key: &str| -> serde_json::Value {
        config
            .get_json(key)
            .ok()
            .and_then(|s| serde_json::from_str(&s).ok())
            .unwrap_or(serde_json::Value::Null)
    };
    let endpoints = |key: &str| -> Vec<String> {
        match get(key) {
            serde_json::Value::Array(v) => v
                .iter()
                .filter_map(|e| e.as_str().map(str::to_owned))
                .collect(),
            // A per-mode map (`{peer: [...], router: [...]}`): every mode's.
            serde_json::Value::Object(m) => m
                .values()
                .filter_map(serde_json::Value::as_array)
                .flatten()
                .filter_map(|e| e.as_str().map(str::to_owned))
                .collect(),
            _ => Vec::new(),
        }
    };
    let set = |key: &str| get(key).as_str().is_some_and(|s| !s.is_empty());
    let listen = endpoints("listen/endpoints");
    let connect = endpoints("connect/endpoints");
    let mut gaps = Vec::new();
    if listen.is_empty() && connect.is_empty() {
        gaps.push("no endpoint to listen on or connect to".to_owned());
    }
    for e in listen.iter().chain(&connect) {
        if e.starts_with("tls/") {
            gaps.push(format!(
                "endpoint `{e}` is TLS over TCP, which zenoh 1.10.2 cannot run safely (its link reads \
                 and writes one rustls stream at once, eclipse-zenoh/zenoh#2557): use `quic/` with the \
                 same certificates"
            ));
        } else if !e.starts_with("quic/") {
            gaps.push(format!("endpoint `{e}` is not `quic/`"));
        }
    }
    if get("transport/link/protocols") != serde_json::json!(["quic"]) {
        gaps.push(format!(
            "`transport/link/protocols` is {} (want [\"quic\"])",
            get("transport/link/protocols")
        ));
    }
    if get("transport/link/tls/enable_mtls") != serde_json::Value::Bool(true) {
        gaps.push("`transport/link/tls/enable_mtls` is not true".to_owned());
    }
    if !set("transport/link/tls/root_ca_certificate")
        && !set("transport/link/tls/root_ca_certificate_base64")
    {
        gaps.push("no `transport/link/tls/root_ca_certificate`".to_owned());
    }
    for (role, endpoints, cert, key) in [
        (
            "listening",
            &listen,
            "listen_certificate",
            "listen_private_key",
        ),
        (
            "connecting",
            &connect,
            "connect_certificate",
            "connect_private_key",
        ),
    ] {
        if endpoints.is_empty() {
            continue;
        }
        for k in [cert, key] {
            if !set(&format!("transport/link/tls/{k}"))
                && !set(&format!("transport/link/tls/{k}_base64"))
            {
                gaps.push(format!("{role} but no `transport/link/tls/{k}`"));
            }
        }
    }
    if !connect.is_empty()
        && get("transport/link/tls/verify_name_on_connect") == serde_json::Value::Bool(false)
    {
        gaps.push("`transport/link/tls/verify_name_on_connect` is false".to_owned());
    }
    if get("access_control/enabled") != serde_json::Value::Bool(true) {
        gaps.push("`access_control/enabled` is not true".to_owned());
    }
    if get("access_control/default_permission") != serde_json::json!("deny") {
        gaps.push(format!(
            "`access_control/default_permission` is {} (want \"deny\")",
            get("access_control/default_permission")
        ));
    }
    if get("scouting/multicast/enabled") != serde_json::Value::Bool(false) {
        gaps.push("multicast scouting is on".to_owned());
    }
    if get("scouting/gossip/enabled") != serde_json::Value::Bool(false) {
        gaps.push("gossip scouting is on (`scouting/gossip/enabled`)".to_owned());
    }
    gaps
}

/// The round trip assumed without `--link-rtt-ms`, ms.
pub const DEFAULT_LINK_RTT_MS: u32 = 25;

/// The link-recovery settings every session gets unless its config file or `--cfg` sets them,
/// for a link whose round trip is at most `rtt_ms`. With zenoh's defaults (lease 10 s, connect
/// retries backing off 1 -> 2 -> 4 s, open timeout 10 s) a pair took up to 1.7 s (TCP) and
/// 11.2 s (UDP) after a cut to come back; with these, 0-89 ms after the link's return, for
/// cuts of 0.2-30 s on either side, TCP and UDP (measured in the namespace lab, see
/// `docs/bench/2026-12-16-link-recovery.md`):
///
/// - `transport/link/tx/lease` 250 ms, `keep_alive` 5 (one every 50 ms): each side drops a
///   session it has not heard from for 250 ms (above the largest HOLD budget, 100 ms, below
///   TCP's second retransmission), so both sides forget a dead session at about the same
///   time and a new one can be opened at once. On a long link the lease is twice the round
///   trip instead (`max(250, 2 * rtt)`): the accepting side hears nothing for a round trip
///   after its last handshake message, and a shorter lease closes every new session before
///   the opener's first message is through (found by the fault matrix: at 150 ms one way,
///   no session lived longer than 0.7 s and the pair never engaged);
/// - `connect/retry` every 25 ms, without back-off;
/// - `transport/unicast/open_timeout` `max(100, 4 * rtt)` ms: an attempt into a dead link
///   hangs this long, so it bounds the recovery; the handshake takes two round trips;
/// - `transport/unicast/accept_timeout` `max(1000, 6 * rtt)` ms: half-open accepts clear.
#[must_use]
pub fn recovery_defaults(rtt_ms: u32) -> [(&'static str, String); 5] {
    let rtt = u64::from(rtt_ms);
    [
        ("transport/link/tx/lease", (2 * rtt).max(250).to_string()),
        ("transport/link/tx/keep_alive", "5".into()),
        (
            "connect/retry",
            "{period_init_ms:25,period_max_ms:25,period_increase_factor:1}".into(),
        ),
        (
            "transport/unicast/open_timeout",
            (4 * rtt).max(100).to_string(),
        ),
        (
            "transport/unicast/accept_timeout",
            (6 * rtt).max(1000).to_string(),
        ),
    ]
}

fn insert(config: &mut Config, key: &str, value: String) -> Result<(), NetError> {
    config
        .insert_json5(key, &value)
        .map_err(|e| NetError::ConfigValue {
            key: key.to_owned(),
            value,
            reason: e.to_string(),
        })
}

fn json_strings(items: &[String]) -> String {
    serde_json::Value::from(items.to_vec()).to_string()
}

impl NetArgs {
    /// Builds the zenoh configuration: the file (if any), then the flags.
    pub fn zenoh_config(&self) -> Result<Config, NetError> {
        let mut config = match &self.config {
            Some(path) => Config::from_file(path).map_err(|e| NetError::ConfigFile {
                path: path.clone(),
                reason: e.to_string(),
            })?,
            None => Config::default(),
        };
        if let Some(mode) = self.mode {
            insert(
                &mut config,
                "mode",
                serde_json::Value::from(mode.as_str()).to_string(),
            )?;
        }
        if !self.connect.is_empty() {
            insert(
                &mut config,
                "connect/endpoints",
                json_strings(&self.connect),
            )?;
        }
        if !self.listen.is_empty() {
            insert(&mut config, "listen/endpoints", json_strings(&self.listen))?;
        }
        insert(
            &mut config,
            "scouting/multicast/enabled",
            (self.multicast_scouting && !self.no_multicast_scouting).to_string(),
        )?;
        if let Some(transport) = self.transport {
            let low = transport == Transport::LowLatency;
            insert(&mut config, "transport/unicast/lowlatency", low.to_string())?;
            insert(
                &mut config,
                "transport/unicast/qos/enabled",
                (!low).to_string(),
            )?;
        }
        // Link recovery: ours, unless the file changed zenoh's default for the key.
        let zenoh_default = Config::default();
        for (key, value) in recovery_defaults(self.link_rtt_ms.unwrap_or(DEFAULT_LINK_RTT_MS)) {
            if config.get_json(key).ok() == zenoh_default.get_json(key).ok() {
                insert(&mut config, key, value)?;
            }
        }
        for kv in &self.cfg {
            let (key, value) = kv
                .split_once(':')
                .ok_or_else(|| NetError::CfgSyntax(kv.clone()))?;
            insert(&mut config, key, value.to_owned())?;
        }
        Ok(config)
    }

    /// These flags, requiring the secure profile also when `required` (a station
    /// configuration's `require_secure`; it can only add the requirement).
    #[must_use]
    pub fn secure_if(&self, required: bool) -> Self {
        Self {
            require_secure: self.require_secure || required,
            ..self.clone()
        }
    }

    /// These flags with `transport` as the transport when none was given.
    #[must_use]
    pub fn with_default_transport(&self, transport: Transport) -> Self {
        Self {
            transport: Some(self.transport.unwrap_or(transport)),
            ..self.clone()
        }
    }

    /// Opens a session with [`Self::zenoh_config`]; with [`Self::require_secure`], only if
    /// it is the secure profile ([`secure_profile_gaps`]).
    pub async fn open(&self) -> Result<zenoh::Session, NetError> {
        let config = self.zenoh_config()?;
        if self.require_secure {
            let gaps = secure_profile_gaps(&config);
            if !gaps.is_empty() {
                return Err(NetError::Insecure(gaps));
            }
        }
        zenoh::open(config)
            .await
            .map_err(|e| NetError::Open(e.to_string()))
    }
}

/// A publisher that never blocks (`CongestionControl::Drop`), at `priority`, sent at once
/// (no batching) when `express`.
async fn declare_publisher(
    session: &zenoh::Session,
    key: &str,
    priority: zenoh::qos::Priority,
    express: bool,
) -> Result<zenoh::pubsub::Publisher<'static>, String> {
    session
        .declare_publisher(key.to_owned())
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .priority(priority)
        .express(express)
        .await
        .map_err(|e| format!("declaring publisher {key}: {e}"))
}

/// A publisher for the control loop's data (setpoints, states, device commands): never
/// blocks, highest priority, sent at once (`express`: no batching).
pub async fn declare_rt_publisher(
    session: &zenoh::Session,
    key: &str,
) -> Result<zenoh::pubsub::Publisher<'static>, String> {
    declare_publisher(session, key, zenoh::qos::Priority::RealTime, true).await
}

/// A publisher for the station's heartbeat and link health: never blocks, below the control
/// data's priority, batched as zenoh sees fit.
pub(crate) async fn declare_status_publisher(
    session: &zenoh::Session,
    key: &str,
) -> Result<zenoh::pubsub::Publisher<'static>, String> {
    declare_publisher(session, key, zenoh::qos::Priority::InteractiveHigh, false).await
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(listen: &[&str]) -> NetArgs {
        NetArgs {
            listen: listen.iter().map(|s| (*s).to_owned()).collect(),
            ..NetArgs::default()
        }
    }

    #[test]
    fn recovery_defaults_apply_unless_overridden() {
        let get = |a: &NetArgs, k: &str| a.zenoh_config().unwrap().get_json(k).unwrap();
        let plain = NetArgs::default();
        assert_eq!(get(&plain, "transport/link/tx/lease"), "250");
        assert_eq!(get(&plain, "transport/link/tx/keep_alive"), "5");
        assert_eq!(get(&plain, "transport/unicast/open_timeout"), "100");
        assert_eq!(get(&plain, "transport/unicast/accept_timeout"), "1000");
        assert!(get(&plain, "connect/retry").contains("\"period_max_ms\":25"));
        let long = NetArgs {
            link_rtt_ms: Some(700),
            ..NetArgs::default()
        };
        assert_eq!(get(&long, "transport/link/tx/lease"), "1400");
        assert_eq!(get(&long, "transport/unicast/open_timeout"), "2800");
        assert_eq!(get(&long, "transport/unicast/accept_timeout"), "4200");
        let cfg = NetArgs {
            cfg: vec!["transport/link/tx/lease:10000".into()],
            ..NetArgs::default()
        };
        assert_eq!(get(&cfg, "transport/link/tx/lease"), "10000");
        // A config file that sets a key keeps its value.
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("z.json5");
        std::fs::write(&file, "{ transport: { link: { tx: { lease: 3000 } } } }").unwrap();
        let from_file = NetArgs {
            config: Some(file),
            ..NetArgs::default()
        };
        assert_eq!(get(&from_file, "transport/link/tx/lease"), "3000");
        assert_eq!(get(&from_file, "transport/link/tx/keep_alive"), "5");
    }

    #[test]
    fn multicast_scouting_is_off_unless_asked() {
        let c = args(&[]).zenoh_config().unwrap();
        let v = c.get_json("scouting/multicast/enabled").unwrap();
        assert_eq!(v, "false");
        let on = NetArgs {
            multicast_scouting: true,
            ..NetArgs::default()
        };
        let v = on
            .zenoh_config()
            .unwrap()
            .get_json("scouting/multicast/enabled")
            .unwrap();
        assert_eq!(v, "true");
    }

    #[test]
    fn transport_sets_both_keys_and_cfg_still_overrides() {
        let get = |a: &NetArgs, k: &str| a.zenoh_config().unwrap().get_json(k).unwrap();
        let plain = NetArgs::default();
        assert_eq!(get(&plain, "transport/unicast/lowlatency"), "false");
        assert_eq!(get(&plain, "transport/unicast/qos/enabled"), "true");
        let ll = plain.with_default_transport(Transport::LowLatency);
        assert_eq!(get(&ll, "transport/unicast/lowlatency"), "true");
        assert_eq!(get(&ll, "transport/unicast/qos/enabled"), "false");
        // An explicit choice wins over the binary's default.
        let chosen = NetArgs {
            transport: Some(Transport::Default),
            ..NetArgs::default()
        }
        .with_default_transport(Transport::LowLatency);
        assert_eq!(get(&chosen, "transport/unicast/lowlatency"), "false");
        assert_eq!(get(&chosen, "transport/unicast/qos/enabled"), "true");
        let overridden = NetArgs {
            cfg: vec!["transport/unicast/lowlatency:false".into()],
            ..ll
        };
        assert_eq!(get(&overridden, "transport/unicast/lowlatency"), "false");
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let missing = NetArgs {
            config: Some(PathBuf::from("/nonexistent/zenoh.json5")),
            ..NetArgs::default()
        };
        assert!(matches!(
            missing.zenoh_config(),
            Err(NetError::ConfigFile { .. })
        ));
        let cfg = NetArgs {
            cfg: vec!["no-colon".into()],
            ..NetArgs::default()
        };
        assert!(matches!(cfg.zenoh_config(), Err(NetError::CfgSyntax(_))));
        let bad = NetArgs {
            cfg: vec!["no/such/key:1".into()],
            ..NetArgs::default()
        };
        assert!(matches!(
            bad.zenoh_config(),
            Err(NetError::ConfigValue { .. })
        ));
    }

    /// The secure profile as `teleop-certs init` writes it, for a listening peer.
    const SECURE: &str = r#"{
        mode: "peer",
        listen: { endpoints: ["quic/127.0.0.1:7447"] },
        scouting: { multicast: { enabled: false }, gossip: { enabled: false } },
        transport: { link: {
            protocols: ["quic"],
            tls: {
                root_ca_certificate: "/x/ca.pem",
                listen_certificate: "/x/slave.pem",
                listen_private_key: "/x/slave-key.pem",
                connect_certificate: "/x/slave.pem",
                connect_private_key: "/x/slave-key.pem",
                enable_mtls: true,
                verify_name_on_connect: true,
            },
        } },
        access_control: { enabled: true, default_permission: "deny" },
    }"#;

    fn secure() -> Config {
        Config::from_json5(SECURE).expect("the secure profile parses")
    }

    #[test]
    fn the_secure_profile_has_no_gaps_and_each_missing_piece_is_named() {
        assert_eq!(secure_profile_gaps(&secure()), Vec::<String>::new());
        let gaps = |key: &str, value: &str| {
            let mut c = secure();
            c.insert_json5(key, value).expect("settable");
            secure_profile_gaps(&c)
        };
        let one = |key: &str, value: &str, want: &str| {
            let g = gaps(key, value);
            assert!(
                g.len() == 1 && g[0].contains(want),
                "{key} = {value}: {g:?}"
            );
        };
        one("transport/link/tls/enable_mtls", "false", "enable_mtls");
        one("access_control/enabled", "false", "access_control/enabled");
        one(
            "access_control/default_permission",
            r#""allow""#,
            "default_permission",
        );
        one("scouting/multicast/enabled", "true", "multicast");
        one("scouting/gossip/enabled", "true", "gossip");
        one(
            "transport/link/tls/listen_private_key",
            "null",
            "listen_private_key",
        );
        one(
            "transport/link/tls/root_ca_certificate",
            "null",
            "root_ca_certificate",
        );
        // A plaintext endpoint: named, and the protocol list too when it allows tcp.
        one(
            "listen/endpoints",
            r#"["tcp/127.0.0.1:7447"]"#,
            "tcp/127.0.0.1:7447",
        );
        one(
            "transport/link/protocols",
            r#"["quic", "tcp"]"#,
            "protocols",
        );
        // TLS over TCP: named, with the reason (eclipse-zenoh/zenoh#2557).
        let tls = gaps("listen/endpoints", r#"["tls/127.0.0.1:7447"]"#);
        assert!(
            tls.len() == 1 && tls[0].contains("2557") && tls[0].contains("quic/"),
            "{tls:?}"
        );
        // Connecting as well is fine, but only with the listener's name checked.
        assert_eq!(
            gaps("connect/endpoints", r#"["quic/127.0.0.1:7448"]"#),
            Vec::<String>::new()
        );
        let mut c = secure();
        c.insert_json5("connect/endpoints", r#"["quic/127.0.0.1:7448"]"#)
            .expect("settable");
        c.insert_json5("transport/link/tls/verify_name_on_connect", "false")
            .expect("settable");
        let g = secure_profile_gaps(&c);
        assert!(
            g.len() == 1 && g[0].contains("verify_name_on_connect"),
            "{g:?}"
        );
    }

    #[test]
    fn require_secure_refuses_the_default_config_naming_every_gap() {
        let gaps = secure_profile_gaps(&Config::default());
        // zenoh's default listeners (`tcp/[::]:0` for a peer) are plaintext.
        for want in [
            "is not `quic/`",
            "protocols",
            "enable_mtls",
            "access_control/enabled",
        ] {
            assert!(gaps.iter().any(|g| g.contains(want)), "{want}: {gaps:?}");
        }
        let args = NetArgs::default().secure_if(true);
        assert!(args.require_secure);
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .expect("runtime");
        match rt.block_on(args.open()) {
            Err(e @ NetError::Insecure(_)) => {
                let text = e.to_string();
                assert!(text.contains("refusing to start"), "{text}");
                assert!(text.contains("enable_mtls"), "{text}");
            }
            Err(e) => panic!("wrong error: {e}"),
            Ok(_) => panic!("an insecure session opened"),
        }
        assert!(!NetArgs::default().secure_if(false).require_secure);
    }
}
