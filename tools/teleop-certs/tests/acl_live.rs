//! The generated access-control rules, enforced by real zenoh 1.10.2 peer sessions on
//! loopback.
//!
//! The rules alone, without certificates (the QUIC pair with certificates is
//! `tests/tests/secure.rs`): the test takes each role's generated configuration, switches it
//! to TCP and recognises the peers by Zenoh id instead of certificate common name
//! ([`teleop_certs::Subject::ZenohId`]): the same rules, the same three-peer topology (the
//! slave listens, the master dials it and listens for the console, the console dials both),
//! the same peer-to-peer mode with every peer enforcing its own copy. What it shows is that
//! the rules let the pair and the console do their work and stop the console from acting as
//! the master.

use std::time::{Duration, Instant};

use protocol::keys::{self, Rig};
use teleop_certs::{InitOptions, ProfileFiles, Role, Subject, access_control_with, init};
use zenoh::Wait as _;
use zenoh::sample::SampleKind;

const SLAVE_ZID: &str = "a1";
const MASTER_ZID: &str = "a2";
const OPERATOR_ZID: &str = "a3";
const INTRUDER_ZID: &str = "a4";

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

fn set(config: &mut zenoh::Config, key: &str, value: &str) {
    config
        .insert_json5(key, value)
        .unwrap_or_else(|e| panic!("{key} = {value}: {e}"));
}

/// The generated configuration of `role`, on TCP, with ACL subjects by Zenoh id.
fn config(
    files: &ProfileFiles,
    role: Role,
    zid: &str,
    listen: Option<u16>,
    connect: &[u16],
    acl: &serde_json::Value,
) -> zenoh::Config {
    let mut c = zenoh::Config::from_file(files.zenoh_config(role)).expect("generated config");
    set(&mut c, "id", &format!("\"{zid}\""));
    set(&mut c, "transport/link/protocols", "[\"tcp\"]");
    let eps = |ports: &[u16]| {
        serde_json::to_string(
            &ports
                .iter()
                .map(|p| format!("tcp/127.0.0.1:{p}"))
                .collect::<Vec<_>>(),
        )
        .expect("json")
    };
    set(&mut c, "listen/endpoints", &eps(listen.as_slice()));
    set(&mut c, "connect/endpoints", &eps(connect));
    set(&mut c, "access_control", &acl.to_string());
    c
}

fn open(c: zenoh::Config) -> zenoh::Session {
    zenoh::open(c).wait().expect("open session")
}

fn wait_for(what: &str, timeout: Duration, mut ok: impl FnMut() -> bool) {
    let end = Instant::now() + timeout;
    while !ok() {
        assert!(Instant::now() < end, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn the_rules_let_the_pair_work_and_stop_the_console_acting_as_the_master() {
    let tmp = tempfile::tempdir().expect("tempdir");
    init(&InitOptions::new("live", tmp.path())).expect("init");
    let files = ProfileFiles::new(tmp.path());
    let rig = Rig::new("live").expect("rig");
    let acl = access_control_with(&rig, Role::DEFAULT, |role| {
        Subject::ZenohId(
            match role {
                Role::Slave => SLAVE_ZID,
                Role::Master => MASTER_ZID,
                _ => OPERATOR_ZID,
            }
            .to_owned(),
        )
    });
    let (slave_port, master_port) = (free_port(), free_port());
    let slave = open(config(
        &files,
        Role::Slave,
        SLAVE_ZID,
        Some(slave_port),
        &[],
        &acl,
    ));
    let master = open(config(
        &files,
        Role::Master,
        MASTER_ZID,
        Some(master_port),
        &[slave_port],
        &acl,
    ));
    let operator = open(config(
        &files,
        Role::Operator,
        OPERATOR_ZID,
        None,
        &[slave_port, master_port],
        &acl,
    ));
    wait_for("the three sessions", Duration::from_secs(10), || {
        slave.info().peers_zid().wait().count() == 2
            && master.info().peers_zid().wait().count() == 2
    });

    let setpoints = slave
        .declare_subscriber(keys::setpoint(&rig))
        .wait()
        .expect("sub");
    let master_alive = slave
        .liveliness()
        .declare_subscriber(keys::alive_master(&rig))
        .wait()
        .expect("liveliness sub");
    let commands = master
        .declare_subscriber(keys::operator_command(&rig))
        .wait()
        .expect("sub");
    let states = operator
        .declare_subscriber(keys::slave_state(&rig))
        .wait()
        .expect("sub");
    let _slave_token = slave
        .liveliness()
        .declare_token(keys::alive_slave(&rig))
        .wait()
        .expect("token");

    // The master's setpoints reach the slave.
    wait_for("a setpoint from the master", Duration::from_secs(5), || {
        master
            .put(keys::setpoint(&rig), "master")
            .wait()
            .expect("put");
        matches!(
            setpoints.recv_timeout(Duration::from_millis(50)),
            Ok(Some(_))
        )
    });
    while let Ok(Some(_)) = setpoints.try_recv() {}

    // The console's do not, and nor does its claim to be the master's liveliness.
    let _fake = operator
        .liveliness()
        .declare_token(keys::alive_master(&rig))
        .wait()
        .expect("the console declares the master's token locally");
    for _ in 0..20 {
        operator
            .put(keys::setpoint(&rig), "operator")
            .wait()
            .expect("put");
        std::thread::sleep(Duration::from_millis(10));
    }
    master
        .put(keys::setpoint(&rig), "after")
        .wait()
        .expect("put");
    let mut got = Vec::new();
    let end = Instant::now() + Duration::from_millis(500);
    while Instant::now() < end {
        if let Ok(Some(s)) = setpoints.recv_timeout(Duration::from_millis(50)) {
            got.push(String::from_utf8_lossy(&s.payload().to_bytes()).into_owned());
        }
    }
    assert!(got.iter().any(|p| p == "after"), "{got:?}");
    assert!(
        !got.iter().any(|p| p == "operator"),
        "the console moved the slave: {got:?}"
    );
    assert!(
        matches!(master_alive.try_recv(), Ok(None)),
        "the slave saw the console's fake master token"
    );

    // The master's own token is seen.
    let _token = master
        .liveliness()
        .declare_token(keys::alive_master(&rig))
        .wait()
        .expect("token");
    let s = master_alive
        .recv_timeout(Duration::from_secs(5))
        .expect("recv")
        .expect("the master's token");
    assert_eq!(s.kind(), SampleKind::Put);

    // The console's commands reach the master, the slave's states reach the console, and its
    // liveliness query sees both stations.
    wait_for("an operator command", Duration::from_secs(5), || {
        operator
            .put(keys::operator_command(&rig), "engage")
            .wait()
            .expect("put");
        matches!(
            commands.recv_timeout(Duration::from_millis(50)),
            Ok(Some(_))
        )
    });
    wait_for(
        "a slave state at the console",
        Duration::from_secs(5),
        || {
            slave
                .put(keys::slave_state(&rig), "state")
                .wait()
                .expect("put");
            matches!(states.recv_timeout(Duration::from_millis(50)), Ok(Some(_)))
        },
    );
    let replies = operator
        .liveliness()
        .get(keys::alive_any(&rig))
        .timeout(Duration::from_secs(2))
        .wait()
        .expect("liveliness get");
    let mut alive = Vec::new();
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            alive.push(sample.key_expr().as_str().to_owned());
        }
    }
    alive.sort();
    assert!(alive.contains(&keys::alive_master(&rig)), "{alive:?}");
    assert!(alive.contains(&keys::alive_slave(&rig)), "{alive:?}");

    // A peer the rules do not name gets nothing through, though it has a session.
    let intruder = open(config(
        &files,
        Role::Operator,
        INTRUDER_ZID,
        None,
        &[slave_port],
        &acl,
    ));
    wait_for("the intruder's session", Duration::from_secs(10), || {
        slave.info().peers_zid().wait().count() == 3
    });
    for _ in 0..20 {
        intruder
            .put(keys::setpoint(&rig), "intruder")
            .wait()
            .expect("put");
        std::thread::sleep(Duration::from_millis(10));
    }
    std::thread::sleep(Duration::from_millis(200));
    while let Ok(Some(s)) = setpoints.try_recv() {
        assert_ne!(&*s.payload().to_bytes(), b"intruder");
    }

    for s in [intruder, operator, master, slave] {
        s.close().wait().expect("close");
    }
}
