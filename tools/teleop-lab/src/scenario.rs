//! The scenarios: a link (transport, delay, jitter, loss, bursts), the faults put on it on a
//! schedule (outages through the relay's control channel, a step of the delay, signals to the
//! stations' processes), the master's mode, and what is expected of the pair. [`matrix`] is
//! the fault matrix; `quick` gives its short version.

use serde::{Deserialize, Serialize};

/// The zenoh link between the stations.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Transport {
    /// TCP (the relay keeps the stream's order; loss is a stall until the retransmission).
    Tcp,
    /// UDP (datagrams lost, duplicated, reordered).
    Udp,
}

impl Transport {
    /// Lower-case name, the endpoint's protocol.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Tcp => "tcp",
            Self::Udp => "udp",
        }
    }
}

/// The master's `--controller`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Redundant master, TMI null-space law.
    Tmi,
    /// Redundant master, Yoshikawa null-space law.
    Yoshikawa,
    /// The 2-DoF master.
    Rehab,
}

impl Mode {
    /// Lower-case name, the CLI value.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Tmi => "tmi",
            Self::Yoshikawa => "yoshikawa",
            Self::Rehab => "rehab",
        }
    }
}

/// Jitter's distribution (the relay's `jitter_distribution`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Jitter {
    /// Uniform in +-J.
    Uniform,
    /// Normal, standard deviation J.
    Normal,
    /// Pareto (shape 3), mean 0, standard deviation J.
    Pareto,
}

impl Jitter {
    /// The relay's name for it.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Uniform => "uniform",
            Self::Normal => "normal",
            Self::Pareto => "pareto",
        }
    }

    /// The largest offset above the delay the jitter gives in practice, for `jitter_ms`: the
    /// bound of the uniform, 5 standard deviations of the normal (1 in 3.5 million), and for
    /// the Pareto tail (shape 3, scaled to standard deviation J) 10 J (about 1 in 10^4 of the
    /// draws go beyond).
    #[must_use]
    pub fn bound_ms(self, jitter_ms: f64) -> f64 {
        match self {
            Self::Uniform => jitter_ms,
            Self::Normal => 5.0 * jitter_ms,
            Self::Pareto => 10.0 * jitter_ms,
        }
    }
}

/// Gilbert-Elliott burst loss (netem's `gemodel p r`, losing everything in the bad state).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Bursts {
    /// Good -> bad per packet.
    pub p: f64,
    /// Bad -> good per packet (mean burst length 1 / r packets).
    pub r: f64,
}

/// The link's impairments, both directions.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Link {
    /// One-way delay, ms.
    pub delay_ms: f64,
    /// Jitter, ms (0: none).
    pub jitter_ms: f64,
    /// Its distribution.
    pub jitter: Jitter,
    /// Random loss per batch.
    pub loss: f64,
    /// Burst loss.
    pub bursts: Option<Bursts>,
}

impl Default for Link {
    fn default() -> Self {
        Self {
            delay_ms: 0.0,
            jitter_ms: 0.0,
            jitter: Jitter::Uniform,
            loss: 0.0,
            bursts: None,
        }
    }
}

/// Which way(s) an outage cuts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    /// Master -> slave only.
    Up,
    /// Slave -> master only.
    Down,
    /// Both.
    Both,
}

impl Direction {
    /// The relay's name for it.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::Up => "up",
            Self::Down => "down",
            Self::Both => "both",
        }
    }
}

/// A fault, `at_s` seconds after the master started.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Fault {
    /// The relay drops everything (`reset`: and closes the connections) for `for_s`.
    Outage {
        /// Start, s.
        at_s: f64,
        /// Length, s.
        for_s: f64,
        /// Which way(s).
        direction: Direction,
        /// Connections closed (a reset) rather than a silent partition.
        reset: bool,
    },
    /// The one-way delay goes to `to_ms` (linearly over `ramp_s`), stays `for_s`, and comes
    /// back the same way.
    DelayStep {
        /// Start, s.
        at_s: f64,
        /// The delay it goes to, ms.
        to_ms: f64,
        /// Ramp, s (0: a step).
        ramp_s: f64,
        /// Time at `to_ms`, s.
        for_s: f64,
    },
    /// SIGKILL to the master, a new master `restart_after_s` later.
    KillMaster {
        /// When, s.
        at_s: f64,
        /// Restart delay, s.
        restart_after_s: f64,
    },
    /// SIGSTOP to the master, SIGCONT `for_s` later.
    PauseMaster {
        /// When, s.
        at_s: f64,
        /// Paused for, s.
        for_s: f64,
    },
    /// SIGKILL to the slave, a new slave `restart_after_s` later.
    RestartSlave {
        /// When, s.
        at_s: f64,
        /// Restart delay, s.
        restart_after_s: f64,
    },
    /// SIGKILL to the relay (both stations' link goes with it), a new relay on the same ports
    /// `restart_after_s` later: for the stations, a link cut.
    KillRelay {
        /// When, s.
        at_s: f64,
        /// Restart delay, s.
        restart_after_s: f64,
    },
}

impl Fault {
    /// When it starts, s after the master started.
    #[must_use]
    pub const fn at_s(&self) -> f64 {
        match *self {
            Self::Outage { at_s, .. }
            | Self::DelayStep { at_s, .. }
            | Self::KillMaster { at_s, .. }
            | Self::PauseMaster { at_s, .. }
            | Self::RestartSlave { at_s, .. }
            | Self::KillRelay { at_s, .. } => at_s,
        }
    }

    /// When the link is whole again, s after the master started (for a restart: when the new
    /// process is started).
    #[must_use]
    pub fn end_s(&self) -> f64 {
        match *self {
            Self::Outage { at_s, for_s, .. } | Self::PauseMaster { at_s, for_s } => at_s + for_s,
            Self::DelayStep {
                at_s,
                ramp_s,
                for_s,
                ..
            } => at_s + 2.0 * ramp_s + for_s,
            Self::KillMaster {
                at_s,
                restart_after_s,
            }
            | Self::RestartSlave {
                at_s,
                restart_after_s,
            }
            | Self::KillRelay {
                at_s,
                restart_after_s,
            } => at_s + restart_after_s,
        }
    }

    /// Whether it breaks the link (the slave must HOLD); a delay step does not.
    #[must_use]
    pub const fn breaks_link(&self) -> bool {
        !matches!(self, Self::DelayStep { .. })
    }

    /// A short label, e.g. `cut 2 s (reset)`.
    #[must_use]
    pub fn label(&self) -> String {
        match *self {
            Self::Outage {
                for_s,
                direction,
                reset,
                ..
            } => format!(
                "{} {} s{}",
                if reset { "reset" } else { "partition" },
                for_s,
                match direction {
                    Direction::Both => String::new(),
                    d => format!(" ({} only)", d.as_str()),
                }
            ),
            Self::DelayStep { to_ms, ramp_s, .. } if ramp_s > 0.0 => {
                format!("delay ramp to {to_ms} ms")
            }
            Self::DelayStep { to_ms, .. } => format!("delay step to {to_ms} ms"),
            Self::KillMaster {
                restart_after_s, ..
            } => format!("master SIGKILL, restart after {restart_after_s} s"),
            Self::PauseMaster { for_s, .. } => format!("master SIGSTOP {for_s} s"),
            Self::RestartSlave {
                restart_after_s, ..
            } => format!("slave SIGKILL, restart after {restart_after_s} s"),
            Self::KillRelay {
                restart_after_s, ..
            } => format!("relay SIGKILL, restart after {restart_after_s} s"),
        }
    }
}

/// What the pair must do in a scenario.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Expect {
    /// No HOLD once ENABLED, no setpoint rejected as stale (constant delay, jitter, a delay
    /// change within the rule, loss that costs no outage).
    NoHold,
    /// No HOLD, but setpoints may be rejected as stale (a delay that changes faster than the
    /// staleness rule follows); the time in HOLD, if any, is at most 1 s.
    BriefHold,
    /// Every link-breaking fault gives HOLD within the budget and a return within 300 ms of
    /// the link's return (plus the alignment); nothing stale moves the slave. A TCP partition
    /// shorter than zenoh's lease (250 ms) keeps the session, so TCP flushes its backlog at the
    /// heal: it must be rejected as stale.
    HoldAndRecover,
    /// No claim on HOLDs (e.g. 20 % loss, or bursts over TCP, each of which stalls the stream
    /// until its retransmission): measured and reported; nothing stale may move the slave.
    Measure,
}

/// One scenario.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Scenario {
    /// Unique name, e.g. `tcp-delay-100`.
    pub name: String,
    /// The link's transport.
    pub transport: Transport,
    /// The master's controller.
    pub mode: Mode,
    /// Its impairments.
    pub link: Link,
    /// Faults on a schedule.
    pub faults: Vec<Fault>,
    /// How long the master runs, s.
    pub duration_s: f64,
    /// What the pair must do.
    pub expect: Expect,
}

impl Scenario {
    /// A scenario of `duration_s` on a clean `transport` link in `mode`, expecting no HOLD.
    #[must_use]
    pub fn new(name: impl Into<String>, transport: Transport, mode: Mode, duration_s: f64) -> Self {
        Self {
            name: name.into(),
            transport,
            mode,
            link: Link::default(),
            faults: Vec::new(),
            duration_s,
            expect: Expect::NoHold,
        }
    }

    /// The configured one-way delay toward the slave at `t_s` (after the master's start), ms.
    #[must_use]
    pub fn delay_ms_at(&self, t_s: f64) -> f64 {
        let mut d = self.link.delay_ms;
        for f in &self.faults {
            if let Fault::DelayStep {
                at_s,
                to_ms,
                ramp_s,
                for_s,
            } = *f
            {
                let base = self.link.delay_ms;
                let up_end = at_s + ramp_s;
                let down_start = up_end + for_s;
                let ramp = |x: f64| if ramp_s > 0.0 { x / ramp_s } else { 1.0 };
                if t_s >= at_s && t_s < up_end {
                    d = base + (to_ms - base) * ramp(t_s - at_s);
                } else if t_s >= up_end && t_s < down_start {
                    d = to_ms;
                } else if t_s >= down_start && t_s < down_start + ramp_s {
                    d = to_ms + (base - to_ms) * ramp(t_s - down_start);
                }
            }
        }
        d
    }

    /// The round trip the stations are told to expect (`--link-rtt-ms`): twice the largest
    /// one-way delay plus its jitter, at least the stations' default 25 ms.
    #[must_use]
    pub fn link_rtt_ms(&self) -> u32 {
        let mut d = self.link.delay_ms;
        for f in &self.faults {
            if let Fault::DelayStep { to_ms, .. } = *f {
                d = d.max(to_ms);
            }
        }
        let j = self.link.jitter.bound_ms(self.link.jitter_ms).min(200.0);
        (2.0 * (d + j) + 10.0).max(25.0).ceil() as u32
    }
}

/// Every scenario of the fault matrix (`quick`: the short version, seconds each).
#[must_use]
pub fn matrix(quick: bool) -> Vec<Scenario> {
    use Transport::{Tcp, Udp};
    let (steady, faulted) = if quick { (6.0, 8.0) } else { (20.0, 24.0) };
    // Faults start once the pair is ENABLED (start-up, warm-up and alignment take 2-3 s).
    let at = 5.0;
    let mut out = Vec::new();
    let link = |delay_ms: f64, jitter_ms: f64, jitter: Jitter, loss: f64| Link {
        delay_ms,
        jitter_ms,
        jitter,
        loss,
        bursts: None,
    };
    let delays: &[f64] = if quick {
        &[0.0, 100.0]
    } else {
        &[0.0, 25.0, 50.0, 100.0, 150.0, 300.0]
    };
    for &d in delays {
        let mut s = Scenario::new(format!("tcp-delay-{d}"), Tcp, Mode::Tmi, steady);
        s.link = link(d, 0.0, Jitter::Uniform, 0.0);
        out.push(s);
        if !quick || d > 0.0 {
            // Jitter of 10 ms standard deviation (p99 about 23 ms above the delay).
            let mut s = Scenario::new(format!("tcp-delay-{d}-jitter-10"), Tcp, Mode::Tmi, steady);
            s.link = link(d, 10.0, Jitter::Normal, 0.0);
            out.push(s);
        }
    }
    let losses: &[f64] = if quick { &[0.05] } else { &[0.01, 0.05, 0.20] };
    for &p in losses {
        let pct = p * 100.0;
        let mut s = Scenario::new(format!("udp-loss-{pct}"), Udp, Mode::Tmi, steady);
        s.link = link(0.0, 0.0, Jitter::Uniform, p);
        // 20 % random loss is no longer "a lossy link the operator does not notice".
        if p > 0.05 {
            s.expect = Expect::Measure;
        }
        out.push(s);
        if !quick {
            // Over TCP a loss is a stall until the retransmission (about a round trip when
            // data follows, as it always does at 1 kHz): up to 5 % must not be noticed either.
            let mut s = Scenario::new(format!("tcp-loss-{pct}"), Tcp, Mode::Tmi, steady);
            s.link = link(0.0, 0.0, Jitter::Uniform, p);
            if p > 0.05 {
                s.expect = Expect::Measure;
            }
            out.push(s);
        }
    }
    // A step of the delay, 0 -> 150 -> 0 ms.
    let mut s = Scenario::new("tcp-delay-step-150", Tcp, Mode::Tmi, faulted + 2.0);
    s.faults.push(Fault::DelayStep {
        at_s: at,
        to_ms: 150.0,
        ramp_s: 0.0,
        for_s: if quick { 3.0 } else { 5.0 },
    });
    s.expect = Expect::BriefHold;
    out.push(s);
    if !quick {
        // Bursts: 1 in 2000 packets starts one of mean length 50 (50 ms at 1 kHz, longer than
        // the HOLD budget).
        for t in [Udp, Tcp] {
            let mut s = Scenario::new(format!("{}-bursts", t.as_str()), t, Mode::Tmi, steady);
            s.link.bursts = Some(Bursts { p: 0.0005, r: 0.02 });
            s.expect = Expect::Measure;
            out.push(s);
        }
        let mut s = Scenario::new("tcp-delay-ramp-150", Tcp, Mode::Tmi, faulted);
        s.faults.push(Fault::DelayStep {
            at_s: at,
            to_ms: 150.0,
            ramp_s: 5.0,
            for_s: 3.0,
        });
        s.expect = Expect::BriefHold;
        out.push(s);
    }
    let cuts: &[f64] = if quick {
        &[1.0]
    } else {
        &[0.1, 2.0, 10.0, 30.0]
    };
    for &c in cuts {
        for t in [Tcp, Udp] {
            let len = if c > 5.0 { c + 14.0 } else { faulted };
            let mut s = Scenario::new(format!("{}-reset-{c}", t.as_str()), t, Mode::Tmi, len);
            s.faults.push(Fault::Outage {
                at_s: at,
                for_s: c,
                direction: Direction::Both,
                reset: true,
            });
            s.expect = Expect::HoldAndRecover;
            out.push(s);
        }
    }
    // Silent partitions: 2 s both ways and one way (the sessions expire), and 0.2 s, shorter
    // than zenoh's lease, so that the session survives and TCP flushes what it queued at the
    // heal: a backlog the staleness rule must reject.
    for (name, direction, for_s) in [
        ("tcp-partition-2", Direction::Both, 2.0),
        ("tcp-partition-up-2", Direction::Up, 2.0),
        ("tcp-partition-0.2", Direction::Both, 0.2),
    ] {
        if quick && name == "tcp-partition-2" {
            continue;
        }
        let mut s = Scenario::new(name, Tcp, Mode::Tmi, faulted);
        s.faults.push(Fault::Outage {
            at_s: at,
            for_s,
            direction,
            reset: false,
        });
        s.expect = Expect::HoldAndRecover;
        out.push(s);
    }
    let process: &[(&str, Fault)] = &[
        (
            "master-kill",
            Fault::KillMaster {
                at_s: at,
                restart_after_s: 2.0,
            },
        ),
        (
            "master-pause",
            Fault::PauseMaster {
                at_s: at,
                for_s: 2.0,
            },
        ),
        (
            "slave-restart",
            Fault::RestartSlave {
                at_s: at,
                restart_after_s: 1.0,
            },
        ),
    ];
    let modes: &[Mode] = if quick {
        &[Mode::Tmi]
    } else {
        &[Mode::Tmi, Mode::Rehab]
    };
    for &mode in modes {
        for (name, f) in process {
            let len = faulted + 4.0; // a restarted station starts up again
            let mut s = Scenario::new(format!("tcp-{name}-{}", mode.as_str()), Tcp, mode, len);
            s.faults.push(*f);
            s.expect = Expect::HoldAndRecover;
            out.push(s);
        }
    }
    // The relay itself killed (SIGKILL) and restarted 1 s later: a link cut, nothing worse.
    let transports: &[Transport] = if quick { &[Tcp] } else { &[Tcp, Udp] };
    for &t in transports {
        let mut s = Scenario::new(format!("{}-relay-kill", t.as_str()), t, Mode::Tmi, faulted);
        s.faults.push(Fault::KillRelay {
            at_s: at,
            restart_after_s: 1.0,
        });
        s.expect = Expect::HoldAndRecover;
        out.push(s);
    }
    if !quick {
        // The other mode on impaired links too.
        let mut s = Scenario::new("tcp-delay-100-jitter-10-rehab", Tcp, Mode::Rehab, steady);
        s.link = link(100.0, 10.0, Jitter::Normal, 0.0);
        out.push(s);
        let mut s = Scenario::new("udp-loss-5-rehab", Udp, Mode::Rehab, steady);
        s.link = link(0.0, 0.0, Jitter::Uniform, 0.05);
        out.push(s);
        for t in [Tcp, Udp] {
            let mut s = Scenario::new(
                format!("{}-reset-2-rehab", t.as_str()),
                t,
                Mode::Rehab,
                faulted,
            );
            s.faults.push(Fault::Outage {
                at_s: at,
                for_s: 2.0,
                direction: Direction::Both,
                reset: true,
            });
            s.expect = Expect::HoldAndRecover;
            out.push(s);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_the_quick_matrix_is_short() {
        for quick in [true, false] {
            let m = matrix(quick);
            let mut names: Vec<_> = m.iter().map(|s| s.name.clone()).collect();
            names.sort();
            names.dedup();
            assert_eq!(names.len(), m.len());
        }
        let quick: f64 = matrix(true).iter().map(|s| s.duration_s).sum();
        assert!(quick < 120.0, "{quick} s");
    }

    #[test]
    fn the_configured_delay_follows_steps_and_ramps() {
        let mut s = Scenario::new("x", Transport::Tcp, Mode::Tmi, 20.0);
        s.link.delay_ms = 10.0;
        s.faults.push(Fault::DelayStep {
            at_s: 5.0,
            to_ms: 110.0,
            ramp_s: 2.0,
            for_s: 3.0,
        });
        assert_eq!(s.delay_ms_at(4.0), 10.0);
        assert!((s.delay_ms_at(6.0) - 60.0).abs() < 1e-9);
        assert_eq!(s.delay_ms_at(8.0), 110.0);
        assert!((s.delay_ms_at(11.0) - 60.0).abs() < 1e-9);
        assert_eq!(s.delay_ms_at(13.0), 10.0);
        assert_eq!(s.link_rtt_ms(), 230);
    }
}
