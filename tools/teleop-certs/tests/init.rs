//! `teleop-certs init`, through the library and the binary: the files, the certificates, the
//! modes, the refusal to overwrite, and the zenoh configs read back by zenoh itself.

mod common;

use std::net::IpAddr;
use std::os::unix::fs::MetadataExt as _;
use std::path::Path;
use std::process::Command;

use common::{acl_of, allowed, der_of, names, snapshot};
use teleop_certs::{InitOptions, PathStyle, ProfileFiles, Role, init};
use x509_parser::prelude::{FromDer, GeneralName, X509Certificate};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_teleop-certs"))
}

fn mode(p: &Path) -> u32 {
    std::fs::metadata(p).expect("metadata").mode() & 0o777
}

/// Every file `init` writes for `roles`.
fn expected_files(f: &ProfileFiles, roles: &[Role]) -> Vec<std::path::PathBuf> {
    let mut v = vec![f.ca_cert(), f.ca_key(), f.readme()];
    for r in roles {
        v.extend([f.cert(*r), f.key(*r), f.zenoh_config(*r)]);
        if matches!(r, Role::Master | Role::Slave) {
            v.push(f.station_config(*r));
        }
    }
    v.sort();
    v
}

#[test]
fn init_writes_every_file_with_the_right_modes() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("certs");
    let mut opts = InitOptions::new("lab-1", &out);
    opts.roles = Role::ALL.to_vec();
    let report = init(&opts).expect("init");
    let files = ProfileFiles::new(&out);
    let expected = expected_files(&files, Role::ALL);
    let mut written = report.written.clone();
    written.sort();
    assert_eq!(written, expected);
    let on_disk: Vec<_> = snapshot(&out).into_keys().collect();
    assert_eq!(
        on_disk, expected,
        "no other file (no temporary left behind)"
    );
    assert_eq!(mode(&out), 0o700);
    assert_eq!(mode(&files.ca_key()), 0o600);
    assert_eq!(mode(&files.ca_cert()), 0o644);
    for role in Role::ALL {
        assert_eq!(mode(&files.key(*role)), 0o600, "{role} key");
        assert_eq!(mode(&files.cert(*role)), 0o644, "{role} cert");
        let key = std::fs::read_to_string(files.key(*role)).expect("key");
        assert!(
            key.starts_with("-----BEGIN PRIVATE KEY-----"),
            "{role}: PKCS#8"
        );
    }
}

#[test]
fn certificates_have_the_role_common_names_and_the_rig_ca_as_issuer() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut opts = InitOptions::new("bench", tmp.path());
    opts.roles = Role::ALL.to_vec();
    opts.slave_endpoint = "quic/10.0.0.2:7447".into();
    opts.slave_listen = Some("quic/0.0.0.0:7447".into());
    init(&opts).expect("init");
    let files = ProfileFiles::new(tmp.path());

    let ca_der = der_of(&files.ca_cert());
    assert_eq!(
        names(&ca_der),
        ("teleop-bench-ca".to_owned(), "teleop-bench-ca".to_owned())
    );
    let (_, ca) = X509Certificate::from_der(&ca_der).expect("ca");
    assert!(ca.is_ca());
    ca.verify_signature(None).expect("the CA is self-signed");

    for role in Role::ALL {
        let der = der_of(&files.cert(*role));
        let (subject, issuer) = names(&der);
        assert_eq!(subject, format!("teleop-bench-{role}"));
        assert_eq!(issuer, "teleop-bench-ca");
        let (_, cert) = X509Certificate::from_der(&der).expect("leaf");
        assert!(!cert.is_ca(), "{role}");
        cert.verify_signature(Some(ca.public_key()))
            .expect("signed by the rig's CA");
        assert!(cert.validity().is_valid(), "{role}: valid now");
        let days = (cert.validity().not_after.timestamp() - cert.validity().not_before.timestamp())
            / 86_400;
        assert_eq!(days, 366, "{role}: 365 days from now, starting a day back");
        let eku = cert
            .extended_key_usage()
            .expect("eku")
            .expect("eku present")
            .value;
        assert!(
            eku.server_auth && eku.client_auth,
            "{role}: listens and dials"
        );
        let sans: Vec<String> = cert
            .subject_alternative_name()
            .expect("san")
            .expect("san present")
            .value
            .general_names
            .iter()
            .map(|n| match n {
                GeneralName::DNSName(d) => (*d).to_owned(),
                GeneralName::IPAddress(b) => match b.len() {
                    4 => IpAddr::from(<[u8; 4]>::try_from(*b).expect("v4")).to_string(),
                    _ => IpAddr::from(<[u8; 16]>::try_from(*b).expect("v6")).to_string(),
                },
                other => format!("{other}"),
            })
            .collect();
        let text = sans.join(" ");
        assert!(
            text.contains("localhost") && text.contains("127.0.0.1"),
            "{role}: {text}"
        );
        // The slave's certificate is valid for the address the others dial, and only the
        // slave's; nobody's for the wildcard it listens on.
        assert_eq!(
            text.contains("10.0.0.2"),
            *role == Role::Slave,
            "{role}: {text}"
        );
        assert!(!text.contains("0.0.0.0"), "{role}: {text}");
    }
}

#[test]
fn a_second_init_refuses_naming_the_file_and_force_replaces_everything() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("certs");
    let out_s = out.to_str().expect("utf-8");
    let first = bin()
        .args(["init", "--rig", "r1", "--out", out_s])
        .output()
        .expect("run");
    assert!(first.status.success(), "{first:?}");
    let before = snapshot(&out);

    let again = bin()
        .args(["init", "--rig", "r1", "--out", out_s])
        .output()
        .expect("run");
    assert!(!again.status.success());
    let err = String::from_utf8_lossy(&again.stderr);
    let ca = out.join("ca.pem");
    assert!(
        err.contains(&ca.display().to_string()) && err.contains("already exists"),
        "{err}"
    );
    assert!(err.contains("--force"), "{err}");
    assert_eq!(snapshot(&out), before, "nothing touched");

    // One file left over from an earlier profile is enough to refuse, and is named.
    let only = tempfile::tempdir().expect("tempdir");
    std::fs::write(only.path().join("operator-key.pem"), "old").expect("write");
    let e = init(&InitOptions::new("r1", only.path())).expect_err("refused");
    assert!(e.to_string().contains("operator-key.pem"), "{e}");
    assert_eq!(snapshot(only.path()).len(), 1);

    let forced = bin()
        .args(["init", "--rig", "r1", "--out", out_s, "--force"])
        .output()
        .expect("run");
    assert!(forced.status.success(), "{forced:?}");
    let after = snapshot(&out);
    assert_eq!(
        after.keys().collect::<Vec<_>>(),
        before.keys().collect::<Vec<_>>()
    );
    let files = ProfileFiles::new(&out);
    for role in Role::DEFAULT {
        assert_ne!(
            after[&files.key(*role)],
            before[&files.key(*role)],
            "{role}: new key"
        );
        assert_eq!(mode(&files.key(*role)), 0o600);
    }
}

#[test]
fn force_narrows_a_widened_key_back_to_0600() {
    let tmp = tempfile::tempdir().expect("tempdir");
    init(&InitOptions::new("r", tmp.path())).expect("init");
    let key = ProfileFiles::new(tmp.path()).key(Role::Master);
    std::fs::set_permissions(&key, std::os::unix::fs::PermissionsExt::from_mode(0o644))
        .expect("chmod");
    let mut opts = InitOptions::new("r", tmp.path());
    opts.force = true;
    init(&opts).expect("forced init");
    assert_eq!(mode(&key), 0o600);
}

#[test]
fn bad_inputs_are_clear_errors_and_write_nothing() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("certs");
    let out_s = out.to_str().expect("utf-8");
    let cases: &[(&[&str], &[&str])] = &[
        (
            &["--rig", "a/b"],
            &["invalid rig name \"a/b\"", "forbidden character '/'"],
        ),
        (&["--rig", ""], &["invalid rig name", "empty"]),
        (&["--rig", "@x"], &["invalid rig name", "'@'"]),
        (
            &["--rig", "r", "--roles", "master,operator"],
            &["must include slave"],
        ),
        (
            &["--rig", "r", "--roles", "master,slave,robot"],
            &["unknown role \"robot\""],
        ),
        (
            &["--rig", "r", "--slave-endpoint", "tcp/127.0.0.1:7447"],
            &["tcp/127.0.0.1:7447", "QUIC (TLS 1.3) only"],
        ),
        (
            &["--rig", "r", "--slave-endpoint", "quic/0.0.0.0:7447"],
            &["wildcard", "--slave-listen"],
        ),
        (&["--rig", "r", "--san", "not a name"], &["\"not a name\""]),
        (&["--rig", "r", "--days", "0"], &["--days"]),
    ];
    for (args, expected) in cases {
        let o = bin()
            .arg("init")
            .args(*args)
            .args(["--out", out_s])
            .output()
            .expect("run");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} accepted");
        for e in *expected {
            assert!(err.contains(e), "{args:?}: {e:?} not in {err}");
        }
        assert!(!err.contains("panicked"), "{err}");
        assert!(!out.exists(), "{args:?} wrote {}", out.display());
    }
    // The library's error for a rig name keeps the cause.
    let e = init(&InitOptions::new("a b", &out)).expect_err("bad rig");
    assert!(matches!(e, teleop_certs::Error::Rig { .. }), "{e:?}");
    assert!(std::error::Error::source(&e).is_some());
}

#[test]
fn every_zenoh_config_parses_with_zenoh_and_says_what_the_profile_needs() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut opts = InitOptions::new("r", tmp.path().join("p"));
    opts.roles = Role::ALL.to_vec();
    init(&opts).expect("init");
    let files = ProfileFiles::new(tmp.path().join("p"));
    let abs = tmp.path().join("p").canonicalize().expect("canonical");
    for role in Role::ALL {
        let path = files.zenoh_config(*role);
        let config =
            zenoh::Config::from_file(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let get = |k: &str| {
            config
                .get_json(k)
                .unwrap_or_else(|e| panic!("{role}: {k}: {e}"))
        };
        assert_eq!(get("mode"), "\"peer\"", "{role}");
        assert_eq!(get("transport/link/protocols"), "[\"quic\"]");
        assert_eq!(get("scouting/multicast/enabled"), "false");
        assert_eq!(get("scouting/gossip/enabled"), "false");
        assert_eq!(get("transport/link/tls/enable_mtls"), "true");
        assert_eq!(get("transport/link/tls/verify_name_on_connect"), "true");
        // Off: zenoh 1.10.2 panics a link task closing a QUIC link twice with it on
        // (tests/tests/secure.rs::masters_that_come_and_go_re_engage_the_slave_and_no_link_close_panics).
        assert_eq!(get("transport/link/tls/close_link_on_expiration"), "false");
        assert_eq!(
            get("transport/link/rx/max_message_size"),
            teleop_certs::MAX_MESSAGE_SIZE.to_string()
        );
        let sessions: usize = get("transport/unicast/max_sessions").parse().expect("n");
        let pending: usize = get("transport/unicast/accept_pending").parse().expect("n");
        assert!((2..=4).contains(&sessions), "{role}: {sessions}");
        assert!((1..=4).contains(&pending), "{role}: {pending}");
        for (key, file) in [
            ("root_ca_certificate", files.ca_cert()),
            ("listen_certificate", files.cert(*role)),
            ("listen_private_key", files.key(*role)),
            ("connect_certificate", files.cert(*role)),
            ("connect_private_key", files.key(*role)),
        ] {
            let value: String =
                serde_json::from_str(&get(&format!("transport/link/tls/{key}"))).expect("str");
            let expected = abs.join(file.file_name().expect("name"));
            assert_eq!(Path::new(&value), expected, "{role}: {key}");
        }
        let (listen, connect) = (get("listen/endpoints"), get("connect/endpoints"));
        match role {
            Role::Slave => {
                assert_eq!(listen, "[\"quic/127.0.0.1:7447\"]");
                assert_eq!(connect, "[]");
            }
            Role::Master => {
                assert_eq!(listen, "[\"quic/127.0.0.1:7449\"]");
                assert_eq!(connect, "[\"quic/127.0.0.1:7447\"]");
            }
            Role::Operator => {
                assert_eq!(listen, "[]");
                assert_eq!(connect, "[\"quic/127.0.0.1:7447\",\"quic/127.0.0.1:7449\"]");
            }
            Role::MasterDevice => assert_eq!(connect, "[\"quic/127.0.0.1:7449\"]"),
            _ => assert_eq!(connect, "[\"quic/127.0.0.1:7447\"]"),
        }

        let acl = acl_of(&config);
        assert_eq!(acl["enabled"], true);
        assert_eq!(acl["default_permission"], "deny");
        // Every peer carries the same rules, naming every role by its CN.
        let cns: Vec<&str> = acl["subjects"]
            .as_array()
            .expect("subjects")
            .iter()
            .map(|s| s["cert_common_names"][0].as_str().expect("cn"))
            .collect();
        assert_eq!(
            cns,
            Role::ALL
                .iter()
                .map(|r| format!("teleop-r-{r}"))
                .collect::<Vec<_>>()
        );
        for s in acl["subjects"].as_array().expect("subjects") {
            assert_eq!(s["link_protocols"], serde_json::json!(["quic"]));
        }
        // The file's comment states the number and why.
        let text = std::fs::read_to_string(&path).expect("read");
        assert!(text.contains("protocol::MAX_MESSAGE_LEN = 256"), "{role}");
    }
}

#[test]
fn the_acl_names_the_right_common_names_for_the_right_keys() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut opts = InitOptions::new("r", tmp.path());
    opts.roles = Role::ALL.to_vec();
    init(&opts).expect("init");
    let config = zenoh::Config::from_file(ProfileFiles::new(tmp.path()).zenoh_config(Role::Slave))
        .expect("parse");
    let acl = acl_of(&config);
    let cn = |r: &str| format!("teleop-r-{r}");
    let puts = |r: &str| allowed(&acl, &cn(r), "ingress", "put");
    let k = |s: &str| format!("teleop/r/{s}");
    // A subscription is allowed on the exact key and in the stations' form (root `*`).
    let subs = |keys: &[&str]| -> Vec<String> {
        let mut v: Vec<String> = keys
            .iter()
            .flat_map(|s| [format!("teleop/r/{s}"), format!("*/r/{s}")])
            .collect();
        v.sort();
        v
    };
    let owners = |key: &str| -> Vec<&str> {
        [
            "master",
            "slave",
            "operator",
            "master-device",
            "slave-robot",
        ]
        .into_iter()
        .filter(|r| puts(r).contains(&k(key)))
        .collect()
    };
    // Who may put what (ingress: what a peer with that certificate sends us).
    for (key, only) in [
        ("master/setpoint", "master"),
        ("master/heartbeat", "master"),
        ("health/master", "master"),
        ("traffic/master", "master"),
        ("master/device/torque", "master"),
        ("slave/state", "slave"),
        ("slave/heartbeat", "slave"),
        ("health/slave", "slave"),
        ("traffic/slave", "slave"),
        ("slave/robot/command", "slave"),
        ("operator/command", "operator"),
        ("master/device/joint_state", "master-device"),
        ("slave/robot/joint_state", "slave-robot"),
    ] {
        assert_eq!(owners(key), [only], "{key}");
    }
    // Each may declare only its own liveliness token.
    for r in [
        "master",
        "slave",
        "operator",
        "master-device",
        "slave-robot",
    ] {
        assert_eq!(
            allowed(&acl, &cn(r), "ingress", "liveliness_token"),
            [k(&format!("alive/{r}"))],
            "{r}"
        );
    }
    // The subscribers each needs, and no more.
    assert_eq!(
        allowed(&acl, &cn("slave"), "ingress", "declare_subscriber"),
        subs(&[
            "master/setpoint",
            "operator/command",
            "slave/robot/joint_state"
        ])
    );
    assert_eq!(
        allowed(&acl, &cn("master"), "ingress", "declare_subscriber"),
        subs(&[
            "master/device/joint_state",
            "operator/command",
            "slave/state"
        ])
    );
    assert!(
        !allowed(&acl, &cn("operator"), "ingress", "declare_subscriber")
            .contains(&k("master/setpoint"))
    );
    assert_eq!(
        allowed(
            &acl,
            &cn("master"),
            "ingress",
            "declare_liveliness_subscriber"
        ),
        subs(&["alive/slave"])
    );
    assert_eq!(
        allowed(
            &acl,
            &cn("slave"),
            "ingress",
            "declare_liveliness_subscriber"
        ),
        subs(&["alive/master"])
    );
    assert_eq!(
        allowed(&acl, &cn("operator"), "ingress", "liveliness_query"),
        [k("alive/*")]
    );
    // Egress mirrors it: the setpoints go only to the slave's certificate.
    for r in ["master", "operator", "master-device", "slave-robot"] {
        assert!(
            !allowed(&acl, &cn(r), "egress", "put").contains(&k("master/setpoint")),
            "{r}"
        );
    }
    assert!(allowed(&acl, &cn("slave"), "egress", "put").contains(&k("master/setpoint")));
    // Nothing at all for a certificate of the CA with a name no role has, and no message
    // kind the stations do not use.
    for flow in ["ingress", "egress"] {
        for m in [
            "put",
            "delete",
            "declare_subscriber",
            "query",
            "reply",
            "declare_queryable",
            "liveliness_token",
        ] {
            assert!(allowed(&acl, "teleop-r-intruder", flow, m).is_empty());
        }
        for r in [
            "master",
            "slave",
            "operator",
            "master-device",
            "slave-robot",
        ] {
            for m in ["delete", "query", "reply", "declare_queryable"] {
                assert!(allowed(&acl, &cn(r), flow, m).is_empty(), "{r} {flow} {m}");
            }
        }
    }
}

#[test]
fn relative_paths_are_written_as_the_directory_was_given() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let o = bin()
        .current_dir(tmp.path())
        .args([
            "init", "--rig", "r", "--out", "certs", "--paths", "relative",
        ])
        .output()
        .expect("run");
    assert!(o.status.success(), "{o:?}");
    let config = zenoh::Config::from_file(tmp.path().join("certs/slave.json5")).expect("parse");
    assert_eq!(
        config
            .get_json("transport/link/tls/root_ca_certificate")
            .expect("ca"),
        "\"certs/ca.pem\""
    );
    let readme = std::fs::read_to_string(tmp.path().join("certs/README.txt")).expect("readme");
    assert!(
        readme.contains("--station-config certs/slave-station.toml --config certs/slave.json5"),
        "{readme}"
    );
    let _ = PathStyle::Relative;
}

#[test]
fn station_snippets_set_the_rig_and_nothing_the_stations_do_not_know() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let rig = r#"quote"and\back"#;
    let mut opts = InitOptions::new(rig, tmp.path());
    opts.roles = Role::ALL.to_vec();
    init(&opts).expect("init");
    let files = ProfileFiles::new(tmp.path());
    for role in [Role::Master, Role::Slave] {
        let text = std::fs::read_to_string(files.station_config(role)).expect("read");
        let table: toml::Table = toml::from_str(&text).expect("toml");
        assert_eq!(table.len(), 2, "{text}");
        assert_eq!(table["rig"].as_str(), Some(rig));
        // The control thread on SCHED_FIFO, in the stations' own `[rt]` settings.
        let rt: station_runtime::rt::RtSettings = table["rt"]
            .clone()
            .try_into()
            .expect("the stations' [rt] settings");
        assert_eq!(rt.fifo_priority, Some(teleop_certs::FIFO_PRIORITY));
        assert!(rt.cpus.is_empty() && !rt.lock_memory, "{rt:?}");
        assert!(text.contains(&format!("--config {}", files.zenoh_config(role).display())));
        // The ACL of a rig name with quotes still parses.
        zenoh::Config::from_file(files.zenoh_config(role)).expect("parse");
    }
    assert!(!files.station_config(Role::Operator).exists());
}

#[test]
fn the_hidden_option_writes_expired_certificates_under_a_valid_ca() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().to_str().expect("utf-8");
    let o = bin()
        .args([
            "init",
            "--rig",
            "r",
            "--out",
            out,
            "--not-after-days-ago",
            "3",
        ])
        .output()
        .expect("run");
    assert!(o.status.success(), "{o:?}");
    let files = ProfileFiles::new(tmp.path());
    let ca_der = der_of(&files.ca_cert());
    let (_, ca) = X509Certificate::from_der(&ca_der).expect("ca");
    assert!(ca.validity().is_valid());
    let der = der_of(&files.cert(Role::Master));
    let (_, leaf) = X509Certificate::from_der(&der).expect("leaf");
    assert!(!leaf.validity().is_valid());
    let now = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .expect("clock")
        .as_secs() as i64;
    let ago = now - leaf.validity().not_after.timestamp();
    assert!((3 * 86_400 - 60..=3 * 86_400 + 60).contains(&ago), "{ago}");
    // Hidden from --help.
    let help = bin().args(["init", "--help"]).output().expect("help");
    let help = String::from_utf8_lossy(&help.stdout);
    assert!(!help.contains("not-after-days-ago"));
    assert!(help.contains("--paths") && help.contains("relative to the current directory"));
}
