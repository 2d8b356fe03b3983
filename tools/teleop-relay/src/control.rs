//! Changing the link while it runs: the profile's timeline, and a control channel (a TCP
//! socket speaking one line per command) for a test or a person (`nc 127.0.0.1 PORT`).
//!
//! ```text
//! cut [up|down|both] [partition|reset]   start an outage now (both, partition by default)
//! heal [up|down|both]                    end it
//! set [up|down|both] KEY=VALUE ...       change impairments, e.g. set up delay_ms=150 loss=0.01
//! preset NAME | profile PATH             take another profile's impairments (not its schedule)
//! show                                   the impairments in force (JSON)
//! stats                                  the counters so far (JSON)
//! help
//! ```
//!
//! Every command answers one line: `ok ...`, `error: ...` or JSON.

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use crate::link::{DOWN, Link, UP, kind_name, sleep_until, which_name};
use crate::model::Impairment;
use crate::profile::{OutageKind, Profile, Settings, Which, validate_impairment};

const HELP: &str = "commands: cut [up|down|both] [partition|reset] | heal [up|down|both] | \
set [up|down|both] KEY=VALUE ... | preset NAME | profile PATH | show | stats | help";

/// Runs one command line against the link; returns the answer line.
pub fn execute(link: &Link, line: &str) -> String {
    match run(link, line) {
        Ok(answer) => answer,
        Err(e) => format!("error: {e}"),
    }
}

fn run(link: &Link, line: &str) -> Result<String, String> {
    let mut words = line.split_whitespace().peekable();
    let Some(cmd) = words.next() else {
        return Err(HELP.into());
    };
    let mut which = || match words.peek().and_then(|w| Which::parse(w)) {
        Some(w) => {
            words.next();
            w
        }
        None => Which::Both,
    };
    match cmd {
        "cut" => {
            let w = which();
            let kind = match words.next() {
                None | Some("partition") => OutageKind::Partition,
                Some("reset") => OutageKind::Reset,
                Some(other) => return Err(format!("cut: {other:?} is not partition or reset")),
            };
            link.cut(w, kind);
            Ok(format!("ok cut {} {}", which_name(w), kind_name(kind)))
        }
        "heal" => {
            let w = which();
            link.heal(w);
            Ok(format!("ok heal {}", which_name(w)))
        }
        "set" => {
            let w = which();
            let pairs: Vec<&str> = words.collect();
            if pairs.is_empty() {
                return Err("set: give KEY=VALUE pairs, e.g. set up delay_ms=150".into());
            }
            let now = link.impairments();
            let mut next = now.clone();
            for d in [UP, DOWN].into_iter().filter(|d| w.covers(*d)) {
                let mut s = Settings::default();
                for pair in &pairs {
                    let (k, v) = pair
                        .split_once('=')
                        .ok_or(format!("set: {pair:?} is not KEY=VALUE"))?;
                    s.set(k, v, &now[d]).map_err(|e| e.to_string())?;
                }
                s.apply_to(&mut next[d]);
                validate_impairment(&next[d], crate::profile::DIRECTION_NAMES[d])
                    .map_err(|e| e.to_string())?;
            }
            apply(
                link,
                next,
                format!("set {} {}", which_name(w), pairs.join(" ")),
            );
            Ok(format!("ok set {} {}", which_name(w), pairs.join(" ")))
        }
        "preset" | "profile" => {
            let arg = words.next().ok_or(format!("{cmd}: give a name"))?;
            let p = if cmd == "preset" {
                Profile::preset(arg)
            } else {
                Profile::from_file(Path::new(arg))
            }
            .map_err(|e| e.to_string())?;
            apply(link, p.start, format!("{cmd} {arg}"));
            Ok(format!("ok {cmd} {arg}"))
        }
        "show" => serde_json::to_string(&link.impairments()).map_err(|e| e.to_string()),
        "stats" => Ok(link.report().to_string()),
        "help" => Ok(HELP.into()),
        other => Err(format!("unknown command {other:?}; {HELP}")),
    }
}

fn apply(link: &Link, imps: [Impairment; 2], what: String) {
    let [up, down] = imps;
    link.set_impairment(UP, up);
    link.set_impairment(DOWN, down);
    link.event(what);
}

/// Serves the control channel on `listener` (one thread per connection).
pub fn serve(link: Arc<Link>, listener: TcpListener) {
    for conn in listener.incoming() {
        let Ok(conn) = conn else { continue };
        let link = link.clone();
        std::thread::spawn(move || {
            let Ok(mut out) = conn.try_clone() else {
                return;
            };
            for line in BufReader::new(conn).lines() {
                let Ok(line) = line else { return };
                if line.trim().is_empty() {
                    continue;
                }
                let answer = execute(&link, &line);
                if writeln!(out, "{answer}").is_err() {
                    return;
                }
            }
        });
    }
}

/// Sends one command to a relay's control channel and returns its answer (for tests and
/// scripts).
pub fn send(addr: SocketAddr, command: &str) -> std::io::Result<String> {
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(2))?;
    s.set_read_timeout(Some(Duration::from_secs(5)))?;
    writeln!(s, "{command}")?;
    let mut answer = String::new();
    BufReader::new(s).read_line(&mut answer)?;
    Ok(answer.trim_end().to_owned())
}

/// Plays the profile's timeline: its outages (start and end) and its changes (a step, or a
/// linear ramp in 10 ms steps). Returns when the timeline is done or the link stops.
pub fn play_timeline(link: &Link, profile: &Profile) {
    enum Step<'a> {
        Cut(Which, OutageKind),
        Heal(Which),
        Change(&'a crate::profile::Change),
    }
    let mut steps: Vec<(f64, Step)> = Vec::new();
    for o in &profile.outages {
        steps.push((o.at_s, Step::Cut(o.direction, o.kind)));
        steps.push((o.at_s + o.for_s, Step::Heal(o.direction)));
    }
    for c in &profile.changes {
        steps.push((c.at_s, Step::Change(c)));
    }
    steps.sort_by(|a, b| a.0.total_cmp(&b.0));
    for (at_s, step) in steps {
        sleep_until(link, at_s);
        if link.stopping() {
            return;
        }
        match step {
            Step::Cut(w, k) => link.cut(w, k),
            Step::Heal(w) => link.heal(w),
            Step::Change(c) => {
                let from = link.impairments();
                if c.ramp_s > 0.0 {
                    link.event(format!("ramp over {} s begins", c.ramp_s));
                    let n = (c.ramp_s / 0.01).ceil() as usize;
                    for i in 1..=n {
                        sleep_until(link, at_s + c.ramp_s * i as f64 / n as f64);
                        let f = i as f64 / n as f64;
                        link.set_impairment(UP, from[UP].lerp(&c.to[UP], f));
                        link.set_impairment(DOWN, from[DOWN].lerp(&c.to[DOWN], f));
                    }
                } else {
                    link.set_impairment(UP, c.to[UP].clone());
                    link.set_impairment(DOWN, c.to[DOWN].clone());
                }
                link.event(format!(
                    "change: delay up {} ms down {} ms, jitter {}/{} ms, loss {}/{}",
                    c.to[UP].delay_ms,
                    c.to[DOWN].delay_ms,
                    c.to[UP].jitter_ms,
                    c.to[DOWN].jitter_ms,
                    c.to[UP].loss,
                    c.to[DOWN].loss
                ));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::Carriage;

    fn link() -> Arc<Link> {
        Link::new(
            Carriage::Datagram,
            [Impairment::default(), Impairment::default()],
            1,
        )
    }

    #[test]
    fn set_changes_one_side_and_checks_values() {
        let l = link();
        assert_eq!(
            execute(&l, "set up delay_ms=150 loss=0.01"),
            "ok set up delay_ms=150 loss=0.01"
        );
        let [up, down] = l.impairments();
        assert_eq!((up.delay_ms, up.loss, down.delay_ms), (150.0, 0.01, 0.0));
        assert_eq!(
            execute(&l, "set loss=2"),
            "error: up.loss = 2: a probability in [0, 1]"
        );
        assert!(execute(&l, "set delay=3").starts_with("error: no setting named"));
        assert_eq!(
            l.impairments()[UP].loss,
            0.01,
            "a rejected set changes nothing"
        );
    }

    #[test]
    fn cut_and_heal_follow_the_directions() {
        let l = link();
        assert_eq!(execute(&l, "cut down"), "ok cut down partition");
        assert!(l.outage(UP).is_none() && l.outage(DOWN).is_some());
        assert_eq!(execute(&l, "cut both reset"), "ok cut both reset");
        assert!(l.refusing());
        execute(&l, "heal");
        assert!(l.outage(UP).is_none() && l.outage(DOWN).is_none());
        assert!(execute(&l, "cut sideways").starts_with("error"));
        assert!(execute(&l, "fly").starts_with("error: unknown command"));
    }

    #[test]
    fn presets_load_on_cue() {
        let l = link();
        assert_eq!(execute(&l, "preset satellite"), "ok preset satellite");
        assert_eq!(l.impairments()[DOWN].delay_ms, 300.0);
        assert!(execute(&l, "preset moon").contains("moon"));
    }
}
