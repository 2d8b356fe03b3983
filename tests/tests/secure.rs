//! The secure profile with the real stations over QUIC (mutual TLS 1.3) on loopback: `teleop-certs` makes a rig's
//! CA, certificates and Zenoh configurations; the stations run on them with
//! `--require-secure`; peers without the right certificate get no session, and an
//! authenticated peer with the wrong role moves nothing.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use integration_tests::{
    SLAVE_NEAR_START_TOML, Station, args, free_port, free_udp_port, read_json, serial, transitions,
    write_file,
};
use protocol::keys::{self, Rig};
use protocol::{Message, Setpoint, TeleopState, encode_to_vec};
use teleop_certs::{
    CertificateAuthority, InitOptions, LeafSpec, ProfileFiles, Role, Validity, common_name, init,
};

/// A rig's secure profile in a temporary directory, the slave dialled on `slave_port`.
struct SecureRig {
    dir: tempfile::TempDir,
    files: ProfileFiles,
    rig: Rig,
    slave_port: u16,
}

impl SecureRig {
    fn new() -> Result<Self> {
        let dir = tempfile::tempdir()?;
        let (slave_port, master_port) = (free_udp_port()?, free_udp_port()?);
        let rig = format!("sec{}", std::process::id());
        let out = dir.path().join("certs");
        let mut o = InitOptions::new(rig.clone(), &out);
        o.slave_endpoint = format!("quic/127.0.0.1:{slave_port}");
        o.master_endpoint = format!("quic/127.0.0.1:{master_port}");
        o.roles = vec![Role::Master, Role::Slave, Role::Operator];
        init(&o).context("teleop-certs init")?;
        Ok(Self {
            dir,
            files: ProfileFiles::new(out),
            rig: Rig::new(&rig)?,
            slave_port,
        })
    }

    fn path(&self) -> &Path {
        self.dir.path()
    }

    fn station_args(&self, role: Role, duration: f64) -> Vec<String> {
        args(&[
            "--config",
            &self.files.zenoh_config(role).display().to_string(),
            "--require-secure",
            "--rig",
            self.rig.as_str(),
            "--duration",
            &duration.to_string(),
            "--summary",
            &self
                .path()
                .join(format!("{role}.json"))
                .display()
                .to_string(),
        ])
    }

    fn start_slave(&self, duration: f64) -> Result<Station> {
        self.start_slave_with(duration, "")
    }

    /// The slave, its station config `SLAVE_NEAR_START_TOML` and `more`.
    fn start_slave_with(&self, duration: f64, more: &str) -> Result<Station> {
        let toml = format!("{SLAVE_NEAR_START_TOML}{more}");
        let cfg = write_file(self.path(), "slave.toml", &toml)?;
        let mut a = self.station_args(Role::Slave, duration);
        a.extend(args(&["--station-config", &cfg.display().to_string()]));
        let mut s = Station::start("slave-station", "slave", &a, self.path())?;
        s.wait_udp_bound(self.slave_port, integration_tests::WAIT)?;
        Ok(s)
    }

    /// The master on the rig's secure profile, for `duration` s (auto-engaging on the W task).
    fn start_master(&self, duration: f64) -> Result<Station> {
        self.start_master_with(duration, "")
    }

    /// The master, with `toml` as its station config if not empty.
    fn start_master_with(&self, duration: f64, toml: &str) -> Result<Station> {
        let mut a = self.station_args(Role::Master, duration);
        if !toml.is_empty() {
            let cfg = write_file(self.path(), "master.toml", toml)?;
            a.extend(args(&["--station-config", &cfg.display().to_string()]));
        }
        Station::start("master-station", "master", &a, self.path())
    }

    /// Waits for `master` and `slave` to end their runs; their summaries (slave, master).
    fn finish(
        &self,
        master: &mut Station,
        slave: &mut Station,
    ) -> Result<(serde_json::Value, serde_json::Value)> {
        let ok_m = master.wait(Duration::from_secs(60))?;
        let ok_s = slave.wait(Duration::from_secs(60))?;
        if !(ok_m && ok_s) {
            bail!("a station failed\n{}\n{}", master.logs(), slave.logs());
        }
        Ok((
            read_json(&self.path().join("slave.json"))?,
            read_json(&self.path().join("master.json"))?,
        ))
    }

    /// A zenoh configuration that dials only the slave, from `role`'s file, and fails to open
    /// if that session cannot be made (instead of retrying in the background).
    fn dialer(&self, role: Role) -> Result<zenoh::Config> {
        let mut c = zenoh::Config::from_file(self.files.zenoh_config(role))
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let set = |c: &mut zenoh::Config, k: &str, v: String| {
            c.insert_json5(k, &v)
                .map_err(|e| anyhow::anyhow!("{k} = {v}: {e}"))
        };
        set(
            &mut c,
            "connect/endpoints",
            format!(r#"["quic/127.0.0.1:{}"]"#, self.slave_port),
        )?;
        set(&mut c, "listen/endpoints", "[]".into())?;
        set(&mut c, "connect/exit_on_failure", "true".into())?;
        set(&mut c, "connect/timeout_ms", "3000".into())?;
        Ok(c)
    }

    /// `role`'s dialer presenting the certificate `cert`/`key` instead of its own.
    fn dialer_with(&self, role: Role, cert: &Path, key: &Path) -> Result<zenoh::Config> {
        let mut c = self.dialer(role)?;
        for (k, p) in [("connect_certificate", cert), ("connect_private_key", key)] {
            c.insert_json5(
                &format!("transport/link/tls/{k}"),
                &serde_json::Value::from(p.display().to_string()).to_string(),
            )
            .map_err(|e| anyhow::anyhow!("{k}: {e}"))?;
        }
        Ok(c)
    }
}

fn runtime() -> Result<tokio::runtime::Runtime> {
    Ok(tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?)
}

/// Whether a session with `config` opens (the slave accepted it).
fn opens(rt: &tokio::runtime::Runtime, config: zenoh::Config) -> bool {
    rt.block_on(async {
        match zenoh::open(config).await {
            Ok(s) => {
                let _ = s.close().await;
                true
            }
            Err(_) => false,
        }
    })
}

/// A valid-looking setpoint `seq` at the W path's start, sent now.
fn setpoint(seq: u64) -> Result<Vec<u8>> {
    let sent_ns = u64::try_from(
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)?
            .as_nanos(),
    )?;
    let sp = Setpoint {
        seq,
        sent_ns,
        position_m: [0.415, 0.115],
        velocity_mps: [0.0, 0.0],
        engaged: true,
        clutch: false,
        master_state: TeleopState::Enabled,
        session: 1,
    };
    Ok(encode_to_vec(&Message::Setpoint(sp))?)
}

/// Opens a session with `config` and, for `secs`, declares the master's liveliness token and
/// puts setpoints on the rig's setpoint key at 1 kHz; returns how many puts zenoh took.
fn pose_as_master(
    rt: &tokio::runtime::Runtime,
    config: zenoh::Config,
    rig: &Rig,
    secs: f64,
) -> Result<u64> {
    rt.block_on(async {
        let s = zenoh::open(config)
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let _token = s
            .liveliness()
            .declare_token(keys::alive_master(rig))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let publisher = s
            .declare_publisher(keys::setpoint(rig))
            .await
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let start = tokio::time::Instant::now();
        let mut n = 0;
        while start.elapsed().as_secs_f64() < secs {
            if publisher.put(setpoint(n)?).await.is_ok() {
                n += 1;
            }
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        let _ = s.close().await;
        Ok(n)
    })
}

fn cn_of(rig: &Rig, role: Role) -> String {
    common_name(rig, role)
}

#[test]
fn the_secure_pair_engages_over_quic_with_mutual_tls() -> Result<()> {
    let _serial = serial();
    let r = SecureRig::new()?;
    let mut slave = r.start_slave(8.0)?;
    let mut master = r.start_master(6.0)?;
    let (s, m) = r.finish(&mut master, &mut slave)?;
    let enabled = transitions(&s).iter().any(|t| t.1 == "enabled");
    if !enabled {
        bail!(
            "the slave never reached ENABLED over QUIC\n{}\n{}",
            master.logs(),
            slave.logs()
        );
    }
    let rx_s = s["link"]["rx"].as_u64().unwrap_or(0);
    let rx_m = m["link"]["rx"].as_u64().unwrap_or(0);
    println!("secure pair: slave rx {rx_s} setpoints, master rx {rx_m} states");
    assert!(
        rx_s > 1000 && rx_m > 1000,
        "slave rx {rx_s}, master rx {rx_m}"
    );
    Ok(())
}

#[test]
fn require_secure_refuses_a_plain_session_naming_what_is_missing() -> Result<()> {
    let _serial = serial();
    let dir = tempfile::tempdir()?;
    let port = free_port()?;
    for (binary, role) in [("slave-station", "slave"), ("master-station", "master")] {
        let a = args(&[
            "--listen",
            &format!("tcp/127.0.0.1:{port}"),
            "--require-secure",
            "--duration",
            "5",
        ]);
        let mut st = Station::start(binary, role, &a, dir.path())?;
        let ok = st.wait(Duration::from_secs(30))?;
        let logs = st.logs();
        assert!(!ok, "{binary} started insecure\n{logs}");
        for want in [
            "refusing to start",
            "endpoint `tcp/127.0.0.1",
            "enable_mtls",
            "access_control/enabled",
        ] {
            assert!(logs.contains(want), "{binary}: no `{want}` in\n{logs}");
        }
    }
    // The station configuration's `require_secure = true` does the same.
    let cfg = write_file(dir.path(), "slave.toml", "require_secure = true\n")?;
    let a = args(&[
        "--listen",
        &format!("tcp/127.0.0.1:{port}"),
        "--station-config",
        &cfg.display().to_string(),
        "--duration",
        "5",
    ]);
    let mut st = Station::start("slave-station", "slave-cfg", &a, dir.path())?;
    assert!(!st.wait(Duration::from_secs(30))?, "{}", st.logs());
    assert!(st.logs().contains("refusing to start"), "{}", st.logs());
    Ok(())
}

#[test]
fn no_session_without_a_certificate_of_the_rig() -> Result<()> {
    let _serial = serial();
    let r = SecureRig::new()?;
    let mut slave = r.start_slave(40.0)?;
    let rt = runtime()?;
    let hostile = r.path().join("hostile");
    std::fs::create_dir_all(&hostile)?;
    let ca = CertificateAuthority::load(&r.files.ca_cert(), &r.files.ca_key())?;
    let operator_cn = cn_of(&r.rig, Role::Operator);

    // The control: the operator's own certificate gets a session.
    assert!(opens(&rt, r.dialer(Role::Operator)?), "{}", slave.logs());

    // No certificate at all.
    let mut none = r.dialer(Role::Operator)?;
    for k in ["connect_certificate", "connect_private_key"] {
        none.insert_json5(&format!("transport/link/tls/{k}"), "null")
            .map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    none.insert_json5("transport/link/tls/enable_mtls", "false")
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    assert!(
        !opens(&rt, none),
        "a peer without a certificate got a session"
    );

    // A certificate with the operator's name from another CA.
    let rogue = CertificateAuthority::generate("rogue-ca", Validity::days_from_now(1))?;
    let (cert, key) = rogue
        .issue(&LeafSpec::new(&operator_cn, Validity::days_from_now(1)))?
        .write(&hostile, "rogue-operator", false)?;
    assert!(
        !opens(&rt, r.dialer_with(Role::Operator, &cert, &key)?),
        "a certificate of another CA got a session"
    );

    // An expired certificate of the rig's own CA.
    let (cert, key) = ca
        .issue(&LeafSpec::new(&operator_cn, Validity::expired_days_ago(1)))?
        .write(&hostile, "expired-operator", false)?;
    assert!(
        !opens(&rt, r.dialer_with(Role::Operator, &cert, &key)?),
        "an expired certificate got a session"
    );

    // Plaintext TCP and plaintext UDP to the QUIC port.
    for proto in ["tcp", "udp"] {
        let mut plain = zenoh::Config::default();
        for (k, v) in [
            (
                "connect/endpoints",
                format!(r#"["{proto}/127.0.0.1:{}"]"#, r.slave_port),
            ),
            ("connect/exit_on_failure", "true".into()),
            ("connect/timeout_ms", "3000".into()),
            ("scouting/multicast/enabled", "false".into()),
        ] {
            plain
                .insert_json5(k, &v)
                .map_err(|e| anyhow::anyhow!("{k}: {e}"))?;
        }
        assert!(!opens(&rt, plain), "a plaintext {proto} peer got a session");
    }

    drop(rt);
    assert!(slave.stop(integration_tests::STOP)?, "{}", slave.logs());
    Ok(())
}

/// An authenticated peer with a role that may not drive the slave (the operator's certificate,
/// or the rig CA's certificate with a common name of no role) opens a session, declares the
/// master's liveliness token and puts valid setpoints for 3 s: nothing reaches the slave's
/// setpoint input and the slave never leaves DISABLED.
#[test]
fn an_authenticated_peer_of_the_wrong_role_moves_nothing() -> Result<()> {
    let _serial = serial();
    let r = SecureRig::new()?;
    let mut slave = r.start_slave(40.0)?;
    let rt = runtime()?;
    let hostile = r.path().join("hostile");
    std::fs::create_dir_all(&hostile)?;
    let ca = CertificateAuthority::load(&r.files.ca_cert(), &r.files.ca_key())?;
    let stranger_cn = format!("teleop-{}-intruder", r.rig.as_str());
    let (cert, key): (PathBuf, PathBuf) = ca
        .issue(&LeafSpec::new(&stranger_cn, Validity::days_from_now(1)))?
        .write(&hostile, "stranger", false)?;
    let put_operator = pose_as_master(&rt, r.dialer(Role::Operator)?, &r.rig, 3.0)?;
    let put_stranger = pose_as_master(
        &rt,
        r.dialer_with(Role::Operator, &cert, &key)?,
        &r.rig,
        3.0,
    )?;
    drop(rt);
    assert!(slave.stop(integration_tests::STOP)?, "{}", slave.logs());
    let s = read_json(&r.path().join("slave.json"))?;
    let rx = s["link"]["rx"].as_u64().unwrap_or(u64::MAX);
    let rejected = s["link"]["rejected"].as_u64().unwrap_or(u64::MAX);
    let moved: Vec<_> = transitions(&s)
        .into_iter()
        .filter(|t| t.1 != "disabled")
        .collect();
    println!(
        "operator put {put_operator}, stranger put {put_stranger} setpoints; slave rx {rx}, \
         rejected {rejected}, transitions {moved:?}"
    );
    assert!(put_operator > 500 && put_stranger > 500);
    assert_eq!(rx, 0, "setpoints of a wrong role arrived\n{}", slave.logs());
    assert_eq!(rejected, 0);
    assert!(moved.is_empty(), "the slave moved: {moved:?}");
    Ok(())
}

/// The control of the test above: the same injection with the master's own certificate does
/// reach the slave (so the zeros above are the access control's, not a broken injection).
#[test]
fn the_same_setpoints_with_the_masters_certificate_arrive() -> Result<()> {
    let _serial = serial();
    let r = SecureRig::new()?;
    let mut slave = r.start_slave(40.0)?;
    let rt = runtime()?;
    let put = pose_as_master(&rt, r.dialer(Role::Master)?, &r.rig, 2.0)?;
    drop(rt);
    assert!(slave.stop(integration_tests::STOP)?, "{}", slave.logs());
    let s = read_json(&r.path().join("slave.json"))?;
    let rx = s["link"]["rx"].as_u64().unwrap_or(0);
    println!("master's certificate: put {put}, slave rx {rx}");
    assert!(rx > put / 2, "put {put}, slave rx {rx}\n{}", slave.logs());
    Ok(())
}

/// The hostile-traffic test on the secure profile: while the pair runs the W task, a third
/// process with the operator's certificate and **no rules of its own** (a rogue console)
/// floods the rig's keys for 6 s as fast as the link takes it: random bytes, oversized
/// payloads, valid-looking setpoints of fresh sessions, a replayed setpoint, foreign slave
/// states, junk on the other keys, and it declares both stations' liveliness tokens. The
/// stations' access control delivers none of it: neither input rejects a single payload (what
/// arrives is only the other station's), the slave takes the master's setpoints throughout,
/// and the pair stays engaged. (HOLDs and loop timing under the flood against the same run
/// without one are measured outside CI: `docs/bench/2026-12-23-flood.md`.)
#[test]
fn a_flood_from_an_authenticated_rogue_peer_is_not_delivered() -> Result<()> {
    let _serial = serial();
    let r = SecureRig::new()?;
    let rt = integration_tests::flood_station_toml();
    let mut slave = r.start_slave_with(16.0, &rt)?;
    let mut master = r.start_master_with(13.0, &rt)?;
    std::thread::sleep(Duration::from_secs(3));
    let report = integration_tests::flood(&args(&[
        "--config",
        &r.files.zenoh_config(Role::Operator).display().to_string(),
        "--cfg",
        "access_control/enabled:false",
        "--cfg",
        "listen/endpoints:[]",
        "--rig",
        r.rig.as_str(),
        "--duration",
        "6",
        "--settle",
        "0.5",
        "--rate",
        &integration_tests::flood_rate().to_string(),
    ]))?;
    let (s, m) = r.finish(&mut master, &mut slave)?;
    integration_tests::record_flood("secure", &report, &s, &m)?;
    let puts = report["puts"].as_u64().unwrap_or(0);
    let (rx_s, tx_m) = (
        s["link"]["rx"].as_u64().unwrap_or(0),
        m["link"]["tx"].as_u64().unwrap_or(0),
    );
    println!(
        "flood {report}\nslave link {}, hold {}, loop {}, process {}\nmaster link {}, loop {}, \
         process {}",
        s["link"], s["hold"], s["loop"], s["process"], m["link"], m["loop"], m["process"]
    );
    if integration_tests::flood_rate() == 0 {
        assert!(puts > 5_000, "the flood put only {puts} payloads");
    }
    // What the flood would be rejected as, had any of it been delivered (a station's own
    // start may add a few `no_live_peer`: its peer's first messages before its token).
    for reason in [
        "wrong_version",
        "malformed",
        "wrong_kind",
        "replayed",
        "foreign_session",
        "seq_jump",
    ] {
        for (who, summary) in [("slave", &s), ("master", &m)] {
            let n = summary["link"]["rejected_by"][reason].as_u64().unwrap_or(0);
            assert_eq!(
                n, 0,
                "{who} rejected {n} as {reason}: the flood was delivered"
            );
        }
    }
    assert!(
        rx_s * 10 >= tx_m * 9,
        "the slave took {rx_s} of the master's {tx_m} setpoints"
    );
    let tr = transitions(&s);
    assert!(tr.iter().any(|t| t.1 == "enabled"), "{tr:?}");
    assert!(!tr.iter().any(|t| t.1 == "fault"), "{tr:?}");
    Ok(())
}

/// Masters come and go on the secure profile (and an operator console opens and closes its
/// session between them): each new master engages the slave, and no zenoh task panics on
/// closing a QUIC link. Zenoh 1.10.2 panics (`handle should be set`, `zenoh-link-commons`
/// `src/tls.rs`) when a link is closed twice and `close_link_on_expiration` is on, which
/// `teleop-certs` therefore leaves off.
#[test]
fn masters_that_come_and_go_re_engage_the_slave_and_no_link_close_panics() -> Result<()> {
    let _serial = serial();
    let r = SecureRig::new()?;
    let lives = 3;
    let mut slave = r.start_slave(integration_tests::CAP_S)?;
    let rt = runtime()?;
    let mut logs = String::new();
    for life in 0..lives {
        let mut master = r.start_master(5.0)?;
        if !master.wait(Duration::from_secs(60))? {
            bail!("master life {life} failed\n{}", master.logs());
        }
        let m = read_json(&r.path().join("master.json"))?;
        let engaged = transitions(&m).iter().any(|t| t.1 == "enabled");
        logs.push_str(&master.logs());
        if !engaged {
            bail!("master life {life} never engaged\n{logs}\n{}", slave.logs());
        }
        // A console with the operator's certificate dials the slave and hangs up.
        if !opens(&rt, r.dialer(Role::Operator)?) {
            bail!("the operator's session did not open\n{}", slave.logs());
        }
    }
    if !slave.stop(integration_tests::STOP)? {
        bail!("the slave failed\n{}", slave.logs());
    }
    logs.push_str(&slave.logs());
    let s = read_json(&r.path().join("slave.json"))?;
    let tr = transitions(&s);
    let enabled = tr.iter().filter(|t| t.1 == "enabled").count();
    println!("slave transitions {tr:?}");
    assert!(
        enabled >= lives,
        "{enabled} of {lives} masters engaged: {tr:?}"
    );
    assert!(!tr.iter().any(|t| t.1 == "fault"), "{tr:?}");
    assert!(!logs.contains("panicked"), "a thread panicked\n{logs}");
    Ok(())
}
