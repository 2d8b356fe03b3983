//! `teleop-bench router`, the process as an operator runs it: it says where it listens, two
//! zenoh clients exchange a message through it (they know only the router's endpoint), it
//! stops on SIGTERM; and bad endpoints are clear errors. No timing is asserted beyond
//! generous timeouts, so a loaded host passes.

use std::io::{BufRead, BufReader};
use std::net::TcpListener;
use std::process::{Child, Command, Output, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use station_runtime::net::{Mode, NetArgs, Transport};

fn bench() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_teleop-bench"));
    c.env("RUST_BACKTRACE", "0");
    c
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

/// Killed on drop, so that a failed test leaves no router behind.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Waits for the child to exit, at most `timeout`.
fn wait_exit(child: &mut Child, timeout: Duration) -> std::process::ExitStatus {
    let t0 = Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("try_wait") {
            return status;
        }
        assert!(t0.elapsed() < timeout, "did not exit within {timeout:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A client session: a zenoh client tries its endpoint once per `open`, with the stations'
/// short open timeout (100 ms), so a loaded host may need another try.
async fn open_retrying(client: &NetArgs) -> zenoh::Session {
    let deadline = Instant::now() + Duration::from_secs(60);
    loop {
        match client.open().await {
            Ok(s) => return s,
            Err(e) => {
                assert!(Instant::now() < deadline, "no client session in 60 s: {e}");
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
        }
    }
}

#[test]
fn two_clients_exchange_a_message_through_the_router_and_sigterm_stops_it() {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let mut router = Reaped(
        bench()
            .args(["router", "--listen", &endpoint, "--duration", "300"])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("teleop-bench router starts"),
    );
    let stdout = router.0.stdout.take().expect("stdout");
    let (tx, lines) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    let first = lines
        .recv_timeout(Duration::from_secs(60))
        .expect("the router's first line");
    assert!(
        first.starts_with(&format!("listening on {endpoint} (zenoh router ")),
        "{first}"
    );
    assert!(first.contains("multicast scouting off"), "{first}");

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("tokio");
    rt.block_on(async {
        // Clients connect only to the router: whatever reaches one went through it.
        let client = NetArgs {
            mode: Some(Mode::Client),
            connect: vec![endpoint.clone()],
            transport: Some(Transport::LowLatency),
            ..NetArgs::default()
        };
        let a = open_retrying(&client).await;
        let b = open_retrying(&client).await;
        let key = format!("bench/router-test/{}", std::process::id());
        let sub = a.declare_subscriber(key.clone()).await.expect("subscriber");
        let publisher = b.declare_publisher(key).await.expect("publisher");
        // The subscription reaches b through the router after a moment: put until it arrives.
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            publisher
                .put("through the router")
                .await
                .expect("put succeeds");
            match tokio::time::timeout(Duration::from_millis(100), sub.recv_async()).await {
                Ok(Ok(sample)) => {
                    assert_eq!(sample.payload().to_bytes().as_ref(), b"through the router");
                    break;
                }
                _ => assert!(
                    Instant::now() < deadline,
                    "no message through the router within 60 s"
                ),
            }
        }
        let _ = a.close().await;
        let _ = b.close().await;
    });

    let term = Command::new("kill")
        .args(["-TERM", &router.0.id().to_string()])
        .status()
        .expect("kill runs");
    assert!(term.success());
    let status = wait_exit(&mut router.0, Duration::from_secs(30));
    assert!(status.success(), "the router exited with {status}");
    let last = lines
        .recv_timeout(Duration::from_secs(10))
        .expect("the router's last line");
    assert!(last.starts_with("stopped after "), "{last}");
}

fn run(args: &[&str]) -> Output {
    bench()
        .args(args)
        .stdin(Stdio::null())
        .output()
        .expect("teleop-bench runs")
}

fn assert_clear_error(args: &[&str], code: i32, expect: &str) {
    let o = run(args);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(code), "{args:?}: {stderr}");
    assert!(
        stderr.contains(expect),
        "{args:?}: stderr lacks {expect:?}: {stderr}"
    );
    assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
}

#[test]
fn bad_router_endpoints_are_clear_errors() {
    assert_clear_error(&["router"], 2, "--listen");
    assert_clear_error(
        &["router", "--listen", "127.0.0.1:7447"],
        1,
        "not a zenoh endpoint",
    );
    assert_clear_error(
        &["router", "--listen", "tls/127.0.0.1:7447"],
        1,
        "is not built in",
    );
    assert_clear_error(
        &["router", "--listen", "tcp/127.0.0.1:0"],
        1,
        "give an explicit port",
    );
    assert_clear_error(
        &[
            "router",
            "--listen",
            "tcp/127.0.0.1:7447",
            "--duration",
            "0",
        ],
        1,
        "--duration",
    );
    // A port another process listens on.
    let taken = TcpListener::bind("127.0.0.1:0").expect("bind");
    let port = taken.local_addr().expect("addr").port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    assert_clear_error(
        &["router", "--listen", &endpoint, "--duration", "5"],
        1,
        "starting the router on",
    );
}

#[test]
fn help_lists_the_router() {
    let o = run(&["--help"]);
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("router"));
    let o = run(&["router", "--help"]);
    assert!(o.status.success());
    let text = String::from_utf8_lossy(&o.stdout);
    for word in [
        "--listen",
        "--transport",
        "--link-rtt-ms",
        "--cfg",
        "--duration",
    ] {
        assert!(text.contains(word), "router --help lacks {word}");
    }
}
