//! Sessions: which incarnation of its peer a station follows, and what is a replay.
//!
//! Every station draws a session id when it starts ([`SessionIds`]); its messages carry it,
//! and their sequence numbers increase strictly within it. A receiver binds to one peer
//! session at a time ([`SessionGate`]) and rejects, by reason:
//!
//! - `replayed`: a message of the bound session whose `seq` does not increase (the same bytes
//!   again, or the same message re-stamped with a fresh send time);
//! - `foreign_session`: a message of another session while the bound one is alive (a second
//!   master on the rig, or a forged id);
//! - `ended_session`: a message of a session that ended, i.e. whose peer's liveliness token
//!   went away while it was bound (late or replayed traffic of a lost master);
//! - `no_live_peer`: a message while the peer's liveliness token is not there (nothing binds
//!   without a live peer);
//! - `seq_jump`: a message of the bound session numbered more than [`MAX_SEQ_JUMP`] ahead of
//!   the last (no link loses that many; a forged `seq = u64::MAX` would otherwise make every
//!   genuine message after it a replay).
//!
//! A bound session ends when the peer's liveliness token goes away (the peer process is gone
//! or cut off), or when another session of a live peer arrives after the bound one has been
//! silent for [`SESSION_TAKEOVER`] (a peer that died without its token being noticed yet).
//! Two sessions that both keep sending never take over from each other: the first one bound
//! keeps the slave.
//!
//! The master learns what the slave follows from `SlaveState::master_session`
//! ([`MasterSession`]): its own id (acknowledged), none after that from the same slave
//! session (the slave let it go: a new session is started at once; none for
//! [`RENEW_AFTER_S`] from a slave that never followed it, e.g. a restarted one, likewise), or another id for [`REFUSE_AFTER_S`] (another master drives the
//! slave: this one is refused, a named fault).
//!
//! Operator commands carry their console's session and a sequence number;
//! [`CommandFilter`] applies each at most once.
//!
//! Pure code: time comes in as numbers, nothing allocates.

use std::hash::{BuildHasher, Hasher};
use std::time::Duration;

use crate::gate::RejectReason;

/// Session ids: random, never 0, drawn from a seed ([`Self::from_entropy`] for a station).
#[derive(Debug, Clone)]
pub struct SessionIds {
    state: u64,
}

impl SessionIds {
    /// Ids from the process's random hasher keys (seeded by the OS) and the process id:
    /// another sequence in every process.
    #[must_use]
    pub fn from_entropy() -> Self {
        let mut h = std::collections::hash_map::RandomState::new().build_hasher();
        h.write_u32(std::process::id());
        Self::seeded(h.finish())
    }

    /// A reproducible sequence (tests, the offline pair).
    #[must_use]
    pub const fn seeded(seed: u64) -> Self {
        Self { state: seed }
    }

    /// The next id (splitmix64), never 0.
    pub fn next_id(&mut self) -> u64 {
        loop {
            self.state = self.state.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = self.state;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            z ^= z >> 31;
            if z != 0 {
                return z;
            }
        }
    }
}

/// The peer's liveliness as a receive gate sees it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct PeerPresence {
    /// The peer's liveliness token is there.
    pub alive: bool,
    /// Times the token went away so far.
    pub lost_events: u64,
}

/// A bound session silent this long may be replaced by another session of a live peer.
pub const SESSION_TAKEOVER: Duration = Duration::from_secs(2);

/// The most a sequence number may jump ahead within a session: over 16 minutes of messages at
/// 1 kHz, far longer than a session survives a cut (its liveliness lease is seconds).
pub const MAX_SEQ_JUMP: u64 = 1_000_000;

/// How many ended sessions a gate remembers (their traffic is `ended_session`).
pub const ENDED_SESSIONS: usize = 16;

/// What admitting a message did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Admitted {
    /// A message of the bound session.
    Same,
    /// The message bound its session; `previous` is the session it replaced, if any.
    Bound {
        /// The session it replaced (silent for [`SESSION_TAKEOVER`]), if any.
        previous: Option<u64>,
    },
}

#[derive(Debug, Clone, Copy)]
struct Bound {
    session: u64,
    last_seq: u64,
    last_ns: u64,
}

/// What a gate does with its bound session when the peer's liveliness token goes away.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum OnPeerLost {
    /// The session ends: its messages are `ended_session` from then on, only a new session
    /// binds (the slave's gate of the master's setpoints).
    End,
    /// The session is suspended: a new session binds at once, and the same one may come back
    /// numbered after its last message (the master's gate of the slave's states, which
    /// command nothing: a slave cut off for longer than its lease keeps its session).
    Suspend,
}

/// Binds a receiver to one peer session (see the module docs).
#[derive(Debug, Clone)]
pub struct SessionGate {
    on_lost: OnPeerLost,
    bound: Option<Bound>,
    suspended: Option<Bound>,
    ended: [u64; ENDED_SESSIONS],
    next_ended: usize,
    lost_seen: u64,
    takeover_ns: u64,
    ended_count: u64,
}

impl Default for SessionGate {
    fn default() -> Self {
        Self::new()
    }
}

impl SessionGate {
    /// A gate bound to nothing, with the [`SESSION_TAKEOVER`] silence, that ends its session
    /// when the peer is lost ([`OnPeerLost::End`]).
    #[must_use]
    pub fn new() -> Self {
        Self::on_peer_lost(OnPeerLost::End)
    }

    /// A gate bound to nothing that does `on_lost` when the peer is lost.
    #[must_use]
    pub fn on_peer_lost(on_lost: OnPeerLost) -> Self {
        Self {
            on_lost,
            bound: None,
            suspended: None,
            ended: [0; ENDED_SESSIONS],
            next_ended: 0,
            lost_seen: 0,
            takeover_ns: SESSION_TAKEOVER.as_nanos() as u64,
            ended_count: 0,
        }
    }

    /// The bound session; 0 = none.
    #[must_use]
    pub fn bound(&self) -> u64 {
        self.bound.map_or(0, |b| b.session)
    }

    /// Sessions ended so far (by a liveliness loss or a takeover).
    #[must_use]
    pub fn ended_count(&self) -> u64 {
        self.ended_count
    }

    /// A message of `session` numbered `seq`, arrived at `now_ns` (any monotonic clock),
    /// with the peer's liveliness `peer`: admitted, or why not.
    pub fn admit(
        &mut self,
        session: u64,
        seq: u64,
        now_ns: u64,
        peer: PeerPresence,
    ) -> Result<Admitted, RejectReason> {
        self.note_presence(peer);
        if session == 0 {
            return Err(RejectReason::ForeignSession);
        }
        let ended = self.has_ended(session);
        let Some(b) = &mut self.bound else {
            if ended {
                return Err(RejectReason::EndedSession);
            }
            if !peer.alive {
                return Err(RejectReason::NoLivePeer);
            }
            if let Some(s) = self.suspended.filter(|s| s.session == session) {
                if seq <= s.last_seq {
                    return Err(RejectReason::Replayed);
                }
                if seq - s.last_seq > MAX_SEQ_JUMP {
                    return Err(RejectReason::SeqJump);
                }
            }
            self.suspended = None;
            self.bind(session, seq, now_ns);
            return Ok(Admitted::Bound { previous: None });
        };
        if b.session == session {
            if seq <= b.last_seq {
                return Err(RejectReason::Replayed);
            }
            if seq - b.last_seq > MAX_SEQ_JUMP {
                return Err(RejectReason::SeqJump);
            }
            b.last_seq = seq;
            b.last_ns = now_ns;
            return Ok(Admitted::Same);
        }
        if ended {
            return Err(RejectReason::EndedSession);
        }
        let silent_ns = now_ns.saturating_sub(b.last_ns);
        if !peer.alive || silent_ns < self.takeover_ns {
            return Err(RejectReason::ForeignSession);
        }
        let previous = b.session;
        self.end(previous);
        self.bind(session, seq, now_ns);
        Ok(Admitted::Bound {
            previous: Some(previous),
        })
    }

    /// Ends (or suspends) the bound session if the peer's token went away since the last
    /// look.
    pub fn note_presence(&mut self, peer: PeerPresence) {
        if peer.lost_events != self.lost_seen {
            self.lost_seen = peer.lost_events;
            if let Some(b) = self.bound.take() {
                match self.on_lost {
                    OnPeerLost::End => self.end(b.session),
                    OnPeerLost::Suspend => self.suspended = Some(b),
                }
            }
        }
    }

    fn bind(&mut self, session: u64, seq: u64, now_ns: u64) {
        self.bound = Some(Bound {
            session,
            last_seq: seq,
            last_ns: now_ns,
        });
    }

    fn end(&mut self, session: u64) {
        self.ended[self.next_ended] = session;
        self.next_ended = (self.next_ended + 1) % ENDED_SESSIONS;
        self.ended_count += 1;
    }

    fn has_ended(&self, session: u64) -> bool {
        self.ended.contains(&session)
    }
}

/// The slave has reported no master session for this long (while this master sends, and
/// before it ever followed this session): it will not take it (e.g. it is an ended one), so a
/// new one starts. A slave that followed this session and reports none let it go (it saw the
/// master's token go away): a new session starts at once.
pub const RENEW_AFTER_S: f64 = 0.5;

/// The slave has reported another master's session for this long: this master is refused.
/// Longer than [`SESSION_TAKEOVER`], so that a restarted master is not refused while the
/// slave still waits out its predecessor's silence.
pub const REFUSE_AFTER_S: f64 = 3.0;

/// What the master learnt from a slave state's `master_session`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SessionEvent {
    /// The slave follows this master's session (the first report of it).
    Acknowledged(u64),
    /// The slave let the session go; this master now sends as `new`.
    Renewed {
        /// The session the slave let go.
        old: u64,
        /// The session started.
        new: u64,
    },
    /// The slave follows another master's session `by`: this master is refused.
    Refused {
        /// The session the slave follows.
        by: u64,
    },
    /// The slave no longer reports another master: this master is no longer refused.
    Cleared,
}

/// The master's own session and what the slave says of it (see the module docs).
#[derive(Debug, Clone)]
pub struct MasterSession {
    ids: SessionIds,
    id: u64,
    /// The slave session that followed this session, if one did.
    acknowledged_by: Option<u64>,
    none_since_s: Option<f64>,
    foreign_since_s: Option<f64>,
    refused_by: Option<u64>,
    renewals: u64,
}

impl MasterSession {
    /// A session drawn from `ids`.
    #[must_use]
    pub fn new(mut ids: SessionIds) -> Self {
        let id = ids.next_id();
        Self {
            ids,
            id,
            acknowledged_by: None,
            none_since_s: None,
            foreign_since_s: None,
            refused_by: None,
            renewals: 0,
        }
    }

    /// The session id setpoints carry now.
    #[must_use]
    pub const fn id(&self) -> u64 {
        self.id
    }

    /// The other master's session the slave follows, while this one is refused.
    #[must_use]
    pub const fn refused_by(&self) -> Option<u64> {
        self.refused_by
    }

    /// Sessions started after the first.
    #[must_use]
    pub const fn renewals(&self) -> u64 {
        self.renewals
    }

    /// A fresh slave state of slave session `slave` at `now_s` reports that the slave follows
    /// `reported` (0: none).
    pub fn observe(&mut self, reported: u64, slave: u64, now_s: f64) -> Option<SessionEvent> {
        let was_refused = self.refused_by.is_some();
        if reported == self.id {
            self.none_since_s = None;
            self.foreign_since_s = None;
            self.refused_by = None;
            if was_refused {
                return Some(SessionEvent::Cleared);
            }
            let first = self.acknowledged_by != Some(slave);
            self.acknowledged_by = Some(slave);
            return first.then_some(SessionEvent::Acknowledged(reported));
        }
        if reported == 0 {
            self.foreign_since_s = None;
            self.refused_by = None;
            let since = *self.none_since_s.get_or_insert(now_s);
            // Let go by the slave that followed this session: at once. Not followed yet by
            // this slave (a new one, or this session's first setpoints still on the way):
            // after a while.
            if self.acknowledged_by == Some(slave) || now_s - since >= RENEW_AFTER_S {
                let old = self.id;
                self.id = self.ids.next_id();
                self.renewals += 1;
                self.acknowledged_by = None;
                self.none_since_s = None;
                return Some(SessionEvent::Renewed { old, new: self.id });
            }
            return was_refused.then_some(SessionEvent::Cleared);
        }
        self.none_since_s = None;
        let since = *self.foreign_since_s.get_or_insert(now_s);
        if now_s - since >= REFUSE_AFTER_S && self.refused_by != Some(reported) {
            self.refused_by = Some(reported);
            return Some(SessionEvent::Refused { by: reported });
        }
        None
    }
}

/// How many operator consoles a [`CommandFilter`] remembers.
pub const COMMAND_SESSIONS: usize = 16;

/// Applies each operator command at most once: within a console's session, a command whose
/// `seq` does not increase is `replayed`. The [`COMMAND_SESSIONS`] most recent sessions are
/// remembered (the oldest is forgotten first).
#[derive(Debug, Clone, Default)]
pub struct CommandFilter {
    /// (session, last seq applied), 0 = free slot.
    seen: [(u64, u64); COMMAND_SESSIONS],
    next: usize,
}

impl CommandFilter {
    /// Whether `c` may be applied (and remember it), or why not.
    pub fn admit(&mut self, c: &protocol::Command) -> Result<(), RejectReason> {
        if c.session == 0 {
            return Err(RejectReason::ForeignSession);
        }
        if let Some(slot) = self.seen.iter_mut().find(|(s, _)| *s == c.session) {
            if c.seq <= slot.1 {
                return Err(RejectReason::Replayed);
            }
            slot.1 = c.seq;
            return Ok(());
        }
        self.seen[self.next] = (c.session, c.seq);
        self.next = (self.next + 1) % COMMAND_SESSIONS;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ALIVE: PeerPresence = PeerPresence {
        alive: true,
        lost_events: 0,
    };
    const MS: u64 = 1_000_000;

    #[test]
    fn ids_are_never_zero_and_differ() {
        let mut ids = SessionIds::seeded(0);
        let a: Vec<u64> = (0..1000).map(|_| ids.next_id()).collect();
        assert!(a.iter().all(|&x| x != 0));
        let mut b = a.clone();
        b.sort_unstable();
        b.dedup();
        assert_eq!(b.len(), a.len());
        assert_ne!(
            SessionIds::from_entropy().next_id(),
            SessionIds::from_entropy().next_id()
        );
    }

    #[test]
    fn a_session_binds_with_a_live_peer_and_its_seq_must_increase() {
        let mut g = SessionGate::new();
        let gone = PeerPresence {
            alive: false,
            lost_events: 0,
        };
        assert_eq!(g.admit(7, 1, 0, gone), Err(RejectReason::NoLivePeer));
        assert_eq!(g.admit(0, 1, 0, ALIVE), Err(RejectReason::ForeignSession));
        assert_eq!(
            g.admit(7, 1, 0, ALIVE),
            Ok(Admitted::Bound { previous: None })
        );
        assert_eq!(g.bound(), 7);
        assert_eq!(g.admit(7, 2, MS, ALIVE), Ok(Admitted::Same));
        // The same message again, and an older one: replays.
        assert_eq!(g.admit(7, 2, 2 * MS, ALIVE), Err(RejectReason::Replayed));
        assert_eq!(g.admit(7, 1, 2 * MS, ALIVE), Err(RejectReason::Replayed));
        // Gaps are fine (lost messages), jumps no link could make are not.
        assert_eq!(g.admit(7, 10, 3 * MS, ALIVE), Ok(Admitted::Same));
        assert_eq!(
            g.admit(7, u64::MAX, 4 * MS, ALIVE),
            Err(RejectReason::SeqJump)
        );
        assert_eq!(
            g.admit(7, 11 + MAX_SEQ_JUMP, 4 * MS, ALIVE),
            Err(RejectReason::SeqJump)
        );
        assert_eq!(
            g.admit(7, 10 + MAX_SEQ_JUMP, 5 * MS, ALIVE),
            Ok(Admitted::Same)
        );
    }

    #[test]
    fn a_second_session_is_foreign_while_the_first_keeps_sending() {
        let mut g = SessionGate::new();
        g.admit(7, 1, 0, ALIVE).unwrap();
        for k in 1..10_000u64 {
            assert_eq!(g.admit(7, k + 1, k * MS, ALIVE), Ok(Admitted::Same));
            assert_eq!(
                g.admit(9, k, k * MS, ALIVE),
                Err(RejectReason::ForeignSession)
            );
        }
        assert_eq!(g.bound(), 7);
    }

    #[test]
    fn a_silent_session_is_taken_over_only_by_a_live_peer_after_the_takeover_time() {
        let mut g = SessionGate::new();
        g.admit(7, 1, 0, ALIVE).unwrap();
        let takeover = SESSION_TAKEOVER.as_nanos() as u64;
        assert_eq!(
            g.admit(9, 1, takeover - MS, ALIVE),
            Err(RejectReason::ForeignSession)
        );
        let gone = PeerPresence {
            alive: false,
            lost_events: 0,
        };
        assert_eq!(
            g.admit(9, 2, takeover, gone),
            Err(RejectReason::ForeignSession)
        );
        assert_eq!(
            g.admit(9, 3, takeover, ALIVE),
            Ok(Admitted::Bound { previous: Some(7) })
        );
        // The replaced session has ended: its late traffic never comes back.
        assert_eq!(
            g.admit(7, 2, takeover + MS, ALIVE),
            Err(RejectReason::EndedSession)
        );
    }

    #[test]
    fn a_lost_peer_ends_its_session_and_only_a_new_one_binds() {
        let mut g = SessionGate::new();
        g.admit(7, 1, 0, ALIVE).unwrap();
        g.admit(7, 2, MS, ALIVE).unwrap();
        let lost = PeerPresence {
            alive: false,
            lost_events: 1,
        };
        // Replays of the ended session, same or fresh numbers, before and after a new peer.
        assert_eq!(g.admit(7, 3, 2 * MS, lost), Err(RejectReason::EndedSession));
        assert_eq!(g.bound(), 0);
        assert_eq!(g.admit(9, 1, 3 * MS, lost), Err(RejectReason::NoLivePeer));
        let back = PeerPresence {
            alive: true,
            lost_events: 1,
        };
        assert_eq!(g.admit(7, 4, 4 * MS, back), Err(RejectReason::EndedSession));
        assert_eq!(
            g.admit(9, 1, 5 * MS, back),
            Ok(Admitted::Bound { previous: None })
        );
        assert_eq!(g.admit(7, 5, 6 * MS, back), Err(RejectReason::EndedSession));
        assert_eq!(g.ended_count(), 1);
    }

    #[test]
    fn a_suspended_session_comes_back_numbered_after_its_last_message() {
        let mut g = SessionGate::on_peer_lost(OnPeerLost::Suspend);
        g.admit(7, 1, 0, ALIVE).unwrap();
        g.admit(7, 5, MS, ALIVE).unwrap();
        let lost = PeerPresence {
            alive: true,
            lost_events: 1,
        };
        assert_eq!(g.admit(7, 5, 2 * MS, lost), Err(RejectReason::Replayed));
        assert_eq!(g.bound(), 0);
        assert_eq!(
            g.admit(7, 6, 3 * MS, lost),
            Ok(Admitted::Bound { previous: None })
        );
        // Lost again: another session binds at once.
        let lost = PeerPresence {
            alive: true,
            lost_events: 2,
        };
        assert_eq!(
            g.admit(9, 1, 4 * MS, lost),
            Ok(Admitted::Bound { previous: None })
        );
        assert_eq!(g.ended_count(), 0);
    }

    #[test]
    fn the_master_is_acknowledged_renews_when_let_go_and_is_refused_by_another() {
        const SLAVE: u64 = 5;
        let mut m = MasterSession::new(SessionIds::seeded(1));
        let id = m.id();
        assert_eq!(m.observe(0, SLAVE, 0.0), None);
        assert_eq!(
            m.observe(id, SLAVE, 0.1),
            Some(SessionEvent::Acknowledged(id))
        );
        assert_eq!(m.observe(id, SLAVE, 0.2), None);
        // Let go by the slave that followed it: a new session at once.
        let ev = m.observe(0, SLAVE, 1.0);
        assert!(
            matches!(ev, Some(SessionEvent::Renewed { old, new }) if old == id && new != id),
            "{ev:?}"
        );
        assert_eq!(m.renewals(), 1);
        // Never followed: a new one after RENEW_AFTER_S only.
        let id = m.id();
        assert_eq!(m.observe(0, SLAVE, 1.1), None);
        assert_eq!(m.observe(0, SLAVE, 1.1 + RENEW_AFTER_S * 0.9), None);
        let ev = m.observe(0, SLAVE, 1.1 + RENEW_AFTER_S);
        assert!(
            matches!(ev, Some(SessionEvent::Renewed { old, .. }) if old == id),
            "{ev:?}"
        );
        let id = m.id();
        assert_eq!(
            m.observe(id, SLAVE, 1.7),
            Some(SessionEvent::Acknowledged(id))
        );
        // A restarted slave (another slave session) follows nothing yet: not a let-go, the
        // session is kept while its setpoints bind the new slave.
        assert_eq!(m.observe(0, SLAVE + 1, 1.8), None);
        assert_eq!(
            m.observe(id, SLAVE + 1, 1.81),
            Some(SessionEvent::Acknowledged(id))
        );
        assert_eq!(m.id(), id);
        // Another master's session: refused after REFUSE_AFTER_S, not before.
        assert_eq!(m.observe(42, SLAVE + 1, 2.0), None);
        assert_eq!(m.observe(42, SLAVE + 1, 2.0 + REFUSE_AFTER_S * 0.9), None);
        assert_eq!(m.refused_by(), None);
        assert_eq!(
            m.observe(42, SLAVE + 1, 2.0 + REFUSE_AFTER_S),
            Some(SessionEvent::Refused { by: 42 })
        );
        assert_eq!(m.observe(42, SLAVE + 1, 9.0), None);
        assert_eq!(m.refused_by(), Some(42));
        assert_eq!(m.observe(id, SLAVE + 1, 9.1), Some(SessionEvent::Cleared));
        assert_eq!(m.refused_by(), None);
    }

    #[test]
    fn an_operator_command_is_applied_once() {
        use protocol::{Command, OperatorCommand::Engage};
        let mut f = CommandFilter::default();
        let c = Command::new(5, 1, 0, Engage);
        assert_eq!(f.admit(&c), Ok(()));
        assert_eq!(f.admit(&c), Err(RejectReason::Replayed));
        assert_eq!(f.admit(&Command::new(5, 2, 0, Engage)), Ok(()));
        assert_eq!(f.admit(&Command::new(6, 1, 0, Engage)), Ok(()));
        assert_eq!(
            f.admit(&Command::new(0, 1, 0, Engage)),
            Err(RejectReason::ForeignSession)
        );
        // Many consoles: the oldest is forgotten, the recent ones are not.
        for s in 100..100 + COMMAND_SESSIONS as u64 - 1 {
            f.admit(&Command::new(s, 1, 0, Engage)).unwrap();
        }
        assert_eq!(
            f.admit(&Command::new(6, 1, 0, Engage)),
            Err(RejectReason::Replayed)
        );
    }
}
