//! The live view (`teleop-view`) beside a real pair, read by a real headless browser
//! (Chromium from Debian's packages, `chromium-headless-shell`): the page loads, takes the
//! feed and draws the slave where the slave's own summary says it stopped; the view outlives
//! both stations leaving and sees the next ones.
//!
//! Without a headless Chromium on the PATH the test says so and passes, unless
//! `TELEOP_REQUIRE_BROWSER` is set (`.ci/run` installs the browser and sets it).

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use integration_tests::{
    CAP_S, Ports, SLAVE_NEAR_START_TOML, STOP, Station, WAIT, args, read_json, serial,
    start_master, start_slave, transitions,
};

/// The first headless Chromium on the PATH.
fn browser() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    ["chromium-headless-shell", "chromium", "chromium-browser"]
        .iter()
        .flat_map(|name| std::env::split_paths(&path).map(move |d| d.join(name)))
        .find(|p| p.is_file())
}

/// Starts the view dialling both stations (as a lab's console does); it and its page's
/// address (from its first line).
fn start_view(dir: &Path, ports: Ports) -> Result<(Station, SocketAddr)> {
    let a = args(&[
        "--connect",
        &format!("tcp/127.0.0.1:{}", ports.slave),
        "--connect",
        &format!("tcp/127.0.0.1:{}", ports.master),
        "--http",
        "127.0.0.1:0",
        "--duration",
        &CAP_S.to_string(),
    ]);
    let mut view = Station::start("teleop-view", "view", &a, dir)?;
    let start = Instant::now();
    loop {
        let out = std::fs::read_to_string(&view.stdout_path).unwrap_or_default();
        if let Some(addr) = out
            .split("http://")
            .nth(1)
            .and_then(|s| s.split('/').next())
            .and_then(|s| s.parse().ok())
        {
            return Ok((view, addr));
        }
        if !view.running() || start.elapsed() > WAIT {
            bail!("the view did not start\n{}", view.logs());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A plain HTTP/1.1 GET; the body of a 200 response.
fn get(addr: SocketAddr, path: &str) -> Result<String> {
    let mut s = TcpStream::connect(addr).context("connecting to the view")?;
    s.set_read_timeout(Some(Duration::from_secs(10)))?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )?;
    let mut text = String::new();
    s.read_to_string(&mut text)?;
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    if !head.starts_with("HTTP/1.1 200") {
        bail!("GET {path}: {head}");
    }
    Ok(body.to_owned())
}

/// The value of the attribute `name` of the scene canvas in `dom`.
fn canvas_attr(dom: &str, name: &str) -> Option<String> {
    let canvas = dom
        .split("<canvas id=\"scene\"")
        .nth(1)?
        .split('>')
        .next()?;
    let v = canvas
        .split(&format!("{name}=\""))
        .nth(1)?
        .split('"')
        .next()?;
    Some(v.to_owned())
}

/// The text of the element with id `id` in `dom`.
fn text_of(dom: &str, id: &str) -> Option<String> {
    let rest = dom.split(&format!("id=\"{id}\"")).nth(1)?;
    let inner = rest.split_once('>')?.1.split('<').next()?;
    Some(inner.to_owned())
}

#[test]
fn a_browser_draws_the_slave_where_its_summary_says_it_stopped() -> Result<()> {
    let Some(chromium) = browser() else {
        if std::env::var_os("TELEOP_REQUIRE_BROWSER").is_some() {
            bail!("no headless Chromium on the PATH (apt-get install chromium-headless-shell)");
        }
        println!(
            "SKIPPED: no headless Chromium on the PATH (apt-get install chromium-headless-shell; \
             .ci/run does, and sets TELEOP_REQUIRE_BROWSER)"
        );
        return Ok(());
    };
    let _serial = serial();
    let dir = tempfile::tempdir()?;
    let dir = dir.path();
    let ports = Ports::free()?;
    let mut slave = start_slave(dir, ports.slave, CAP_S, SLAVE_NEAR_START_TOML, &[])?;
    slave.wait_listening(ports.slave, WAIT)?;
    // A master engages the slave, moves it along the W path for a while and leaves: the slave
    // holds where it was, and stays there.
    let listen = format!("tcp/127.0.0.1:{}", ports.master);
    let mut master = start_master(dir, ports.slave, 6.0, "master", &["--listen", &listen])?;
    master.wait_listening(ports.master, WAIT)?;
    let (mut view, addr) = start_view(dir, ports)?;
    if !master.wait(Duration::from_secs(60))? {
        bail!("the master failed\n{}", master.logs());
    }
    let m = read_json(&dir.join("master.json"))?;
    if !transitions(&m).iter().any(|t| t.1 == "enabled") {
        bail!(
            "the master never engaged\n{}\n{}",
            master.logs(),
            slave.logs()
        );
    }
    std::thread::sleep(Duration::from_secs(2));

    let out = Command::new(&chromium)
        .args([
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--virtual-time-budget=5000",
            "--dump-dom",
            &format!("http://{addr}/"),
        ])
        .output()
        .with_context(|| format!("running {}", chromium.display()))?;
    let dom = String::from_utf8_lossy(&out.stdout).into_owned();
    let drawn: u64 = canvas_attr(&dom, "data-drawn")
        .and_then(|v| v.parse().ok())
        .unwrap_or(0);
    let ee = [
        canvas_attr(&dom, "data-ee-x").and_then(|v| v.parse::<f64>().ok()),
        canvas_attr(&dom, "data-ee-y").and_then(|v| v.parse::<f64>().ok()),
    ];
    let slave_state = text_of(&dom, "s-state");
    let master_heard = text_of(&dom, "m-heard");

    let frame_then = get(addr, "/frame.json")?;
    // Where the slave held: its own summary, once stopped.
    if !slave.stop(STOP)? {
        bail!("the slave failed\n{}", slave.logs());
    }
    let s = read_json(&dir.join("slave.json"))?;
    let fin = [
        s["final_ee_m"][0].as_f64().unwrap_or(f64::NAN),
        s["final_ee_m"][1].as_f64().unwrap_or(f64::NAN),
    ];

    // Both stations again: the view, which saw them go, sees the new ones.
    let mut slave2 = start_slave(dir, ports.slave, CAP_S, SLAVE_NEAR_START_TOML, &[])?;
    slave2.wait_listening(ports.slave, WAIT)?;
    let mut master2 = start_master(dir, ports.slave, 4.0, "master2", &["--listen", &listen])?;
    let deadline = Instant::now() + Duration::from_secs(20);
    let heard_again = loop {
        let f: serde_json::Value = serde_json::from_str(&get(addr, "/frame.json")?)?;
        if f["master"]["heard"] == true && f["slave_station"]["heard"] == true {
            break true;
        }
        if Instant::now() > deadline {
            println!("the view after the restart: {f}");
            break false;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    let _ = master2.wait(Duration::from_secs(60))?;
    let _ = slave2.stop(STOP)?;
    let _ = view.stop(STOP)?;
    println!(
        "browser: drawn {drawn} frames, slave at {ee:?} ({slave_state:?}), master {master_heard:?}; \
         the slave's summary: final {fin:?}; transitions {:?}\nthe view's frame then: {frame_then}",
        transitions(&s)
    );
    if drawn == 0 {
        bail!(
            "the page drew nothing\n{}\n--- dom\n{dom}\n--- browser stderr\n{}",
            view.logs(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let [Some(x), Some(y)] = ee else {
        bail!("the page drew no slave\n--- dom\n{dom}");
    };
    // The slave held still from the master's exit to its own stop (HOLD drift is tens of
    // micrometres); the page draws at about 1.25 mm per pixel.
    let err = ((x - fin[0]).powi(2) + (y - fin[1]).powi(2)).sqrt();
    assert!(
        err < 1e-3,
        "drawn at ({x}, {y}), the slave stopped at {fin:?}: {err} m"
    );
    // It had moved: 7 mm from the path's start at first, then along the path.
    let start = [0.415, 0.115];
    let travelled = ((x - start[0]).powi(2) + (y - start[1]).powi(2)).sqrt();
    assert!(
        travelled > 0.01,
        "the slave is drawn {travelled} m from its start"
    );
    assert_eq!(slave_state.as_deref(), Some("hold"), "{dom}");
    assert!(
        master_heard
            .as_deref()
            .is_some_and(|h| h.starts_with("silent")),
        "{master_heard:?}"
    );
    assert!(heard_again, "the view never heard the second master");
    Ok(())
}
