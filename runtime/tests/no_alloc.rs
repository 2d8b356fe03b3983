//! The control-thread path must not allocate in steady state: the teleop state machine, the
//! clutch, the link rule (`LinkMonitor`), the latest-value buffer, the event ring, the latency
//! histogram, the loop itself, the skeleton's step I/O (`RecordTx`, `PeerWatch`), and both
//! stations' control cores (master and slave steps on
//! simulated devices, through `teleop::pair::LoopbackPair`). A counting global allocator counts allocations made by the current thread while
//! counting is switched on (other test threads do not disturb it).
#![allow(clippy::unwrap_used)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::ops::ControlFlow;

use station_runtime::handover::{latest, ring};
use station_runtime::rt::RtLoop;
use teleop::link::{LinkMonitor, LinkRule, LinkRuleSettings};
use teleop::machine::{Clutch, TeleopConfig, TeleopInput, TeleopMachine, Transition};
use teleop::stats::LatencyHistogram;

struct Counting;

thread_local! {
    // Per thread, so that tests running in parallel do not see each other's allocations.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

fn note() {
    // `try_with`: the thread-locals may be gone during thread teardown.
    if COUNTING.try_with(Cell::get).unwrap_or(false) {
        let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
    }
}

// SAFETY: every call forwards to the system allocator unchanged; counting only touches
// const-initialised thread-locals without destructors, which never allocate.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// Runs `f` with counting on for this thread and returns the number of allocations it made.
fn allocations_during(f: impl FnOnce()) -> u64 {
    let before = ALLOCATIONS.with(Cell::get);
    COUNTING.with(|c| c.set(true));
    f();
    COUNTING.with(|c| c.set(false));
    ALLOCATIONS.with(Cell::get) - before
}

#[test]
fn counting_allocator_sees_allocations() {
    let n = allocations_during(|| {
        let v: Vec<u8> = Vec::with_capacity(16);
        std::hint::black_box(v);
    });
    assert_eq!(n, 1);
}

#[derive(Debug, Clone, Copy)]
struct Setpoint {
    seq: u64,
    pos: [f64; 3],
}

#[derive(Debug, Clone, Copy)]
enum Event {
    Transition(Transition),
    Sample { t_s: f64, err: f64 },
}

#[test]
fn control_path_steady_state_allocates_nothing() {
    // Setup (allocates; allowed).
    let mut machine = TeleopMachine::try_new(TeleopConfig::default(), 64).unwrap();
    let mut clutch = Clutch::<3>::new();
    let mut link =
        LinkMonitor::new(LinkRule::new(20.0, LinkRuleSettings::default(), 1000).unwrap());
    let (mut sp_tx, mut sp_rx) = latest(Setpoint {
        seq: 0,
        pos: [0.0; 3],
    });
    let (mut ev_tx, mut ev_rx) = ring::<Event>(256).unwrap();
    let mut hist = LatencyHistogram::new();
    let mut drained = 0usize;
    let mut transitions_seen = 0u64;
    let mut last_seq = 0u64;
    let mut max_err: f64 = 0.0;
    let mut visited = [false; 5];

    // 200 000 steps covering every state: engage, align, enable, link loss, hold, return,
    // clutch, fault, reset; the transition log wraps around (64 entries) many times.
    let n = allocations_during(|| {
        for k in 0..200_000u32 {
            let t = f64::from(k) * 1e-3;
            let phase = k % 1_000;
            let x = 0.1 * (t * 2.0).sin();
            sp_tx.publish_at(
                Setpoint {
                    seq: u64::from(k),
                    pos: [x, 0.2, 0.3],
                },
                u64::from(k) * 1_000_000,
            );
            // A 50 ms outage (HOLD), a 10 ms gap (coasted) and, every 10 s, a 30 ms stall of
            // this loop (the noise window and the adaptive budget).
            let link_up = !(400..450).contains(&phase) && !(700..710).contains(&phase);
            if link_up {
                link.feed(t, u64::from(k), u64::from(k) * 1_000_000);
            }
            let stalled = k % 10_000 == 5_000;
            link.note_delivery_excess(t, if k % 7_000 == 0 { 0.03 } else { 0.0001 });
            let check = link.check(if stalled { t + 0.030 } else { t });
            let _ = link.snapshot(1, 1);
            let link = check.status;
            let s = sp_rx.read();
            last_seq = s.value.seq;
            hist.record_ns(s.age_ns(u64::from(k) * 1_000_000 + 1_500).unwrap_or(0));
            let clutch_pressed = (600..650).contains(&phase);
            let setpoint = clutch.update(clutch_pressed, s.value.pos).unwrap();
            let input = TeleopInput {
                engage: phase == 1,
                disengage: phase == 900,
                fault_reset: phase == 980,
                clutch_pressed,
                link,
                alignment_error_m: if phase < 100 { 0.01 } else { 0.0005 },
                tracking_error_m: if phase == 950 { 1.0 } else { 0.0 },
                limit_violation: false,
                non_finite: false,
                peer_fault: false,
                realign: phase == 750,
                session_refused: false,
            };
            // Disengage at 900 then a tracking error at 950 while disabled does nothing; make
            // the fault reachable by engaging again at 920.
            let input = if phase == 920 {
                TeleopInput {
                    engage: true,
                    ..input
                }
            } else {
                input
            };
            if let Some(tr) = machine.step(t, &input) {
                ev_tx.push(Event::Transition(tr));
            }
            visited[machine.state() as usize] = true;
            ev_tx.push(Event::Sample {
                t_s: t,
                err: setpoint[0] - x,
            });
            drained += ev_rx.drain(|e| match e {
                Event::Transition(tr) => {
                    transitions_seen += 1;
                    assert!(tr.t_s <= t);
                }
                Event::Sample { t_s, err } => {
                    assert!(t_s <= t);
                    max_err = max_err.max(err.abs());
                }
            });
        }
    });
    assert_eq!(n, 0, "control path allocated {n} times in steady state");
    assert!(
        machine.total_transitions() > 1_000,
        "{}",
        machine.total_transitions()
    );
    assert!(machine.log().dropped() > 0);
    assert!(drained > 200_000);
    assert_eq!(transitions_seen, machine.total_transitions());
    assert_eq!(last_seq, 199_999);
    assert!(max_err.is_finite());
    assert_eq!(visited, [true; 5], "every state visited");
}

/// Both control cores, stepped by the loopback pair through start-up, alignment, ENABLED, a
/// mode change, a clutch, a disengage and a re-engage: allocations only at construction.
#[test]
fn both_control_cores_steady_state_allocate_nothing() {
    use control::Path;
    use protocol::NullSpaceLaw;
    use protocol::TeleopState;
    use teleop::master::MasterInput;
    use teleop::pair::{
        LoopbackPair, SLAVE_START_M, master_params, paper_master, paper_slave, slave_params,
    };
    for law in [NullSpaceLaw::Tmi, NullSpaceLaw::Yoshikawa] {
        let master = paper_master(&master_params(1000, law), Path::w_path()).unwrap();
        let slave = paper_slave(&slave_params(1000), SLAVE_START_M).unwrap();
        let mut pair = LoopbackPair::new(master, slave, 1000);
        let mut enabled = 0u32;
        // 12 s: about 9.4 s of alignment from the slave's start to the path start, then
        // ENABLED; both cores' transition logs and statistics run in the counted region.
        let n = allocations_during(|| {
            for _ in 0..12_000 {
                let step = pair.step();
                enabled += u32::from(step.slave.state == TeleopState::Enabled);
            }
            // Commands through the master's step: clutch, a law change, disengage, re-engage.
            let t = 12.0;
            for (k, input) in [
                MasterInput {
                    clutch_press: true,
                    ..MasterInput::default()
                },
                MasterInput {
                    clutch_release: true,
                    set_mode: Some(protocol::NullSpaceLaw::Yoshikawa),
                    ..MasterInput::default()
                },
                MasterInput {
                    disengage: true,
                    ..MasterInput::default()
                },
                MasterInput {
                    engage: true,
                    ..MasterInput::default()
                },
            ]
            .into_iter()
            .enumerate()
            {
                let t = t + k as f64 * 1e-3;
                let _ = pair.master.step(t, &MasterInput { now_s: t, ..input }, 0);
            }
            for _ in 0..1_000 {
                let _ = pair.step();
            }
        });
        assert_eq!(n, 0, "{law:?}: the control cores allocated {n} times");
        assert!(
            enabled > 2_000,
            "{law:?}: slave ENABLED only {enabled} ticks"
        );
        assert!(pair.master.machine().total_transitions() >= 4, "{law:?}");
    }
}

#[test]
fn rt_loop_does_not_allocate_while_running() {
    let mut rt = RtLoop::new(5_000).unwrap();
    let mut stats = None;
    let n = allocations_during(|| {
        stats = Some(rt.run(|tick| {
            if tick.cycle >= 500 {
                ControlFlow::Break(())
            } else {
                ControlFlow::Continue(())
            }
        }));
    });
    assert_eq!(n, 0, "the loop allocated {n} times");
    assert_eq!(stats.unwrap().cycles, 501);
}

#[test]
fn skeleton_step_io_steady_state_allocates_nothing() {
    use protocol::TeleopState;
    use station_runtime::skeleton::{PeerWatch, RecordTx};
    use teleop::machine::TransitionReason;

    #[derive(Clone, Copy)]
    enum Ev {
        Cycle(f64),
        Transition(Transition),
    }
    impl From<Transition> for Ev {
        fn from(t: Transition) -> Self {
            Self::Transition(t)
        }
    }
    let (tx, mut rx) = ring::<Ev>(64).unwrap();
    let mut rec = RecordTx::with_ring(tx, 3);
    let peer = PeerWatch::default();
    let transition = Transition {
        t_s: 0.0,
        from: TeleopState::Disabled,
        to: TeleopState::Aligning,
        reason: TransitionReason::OperatorEngage,
    };
    let mut rt = RtLoop::new(10_000).unwrap();
    let (mut cycles, mut transitions, mut gone, mut last_t_s) = (0u64, 0u64, 0u64, 0.0);
    let n = allocations_during(|| {
        let _ = rt.run(|tick| {
            if tick.cycle >= 2_000 {
                return ControlFlow::Break(());
            }
            gone += u64::from(peer.is_gone());
            let t = (tick.cycle % 100 == 0).then_some(transition);
            rec.push_cycle(tick, t, |t_s, _| Ev::Cycle(t_s));
            rx.drain(|e| match e {
                Ev::Cycle(t_s) => {
                    cycles += 1;
                    last_t_s = t_s;
                }
                Ev::Transition(t) => transitions += u64::from(t.to == TeleopState::Aligning),
            });
            ControlFlow::Continue(())
        });
    });
    assert_eq!(n, 0, "the skeleton's step I/O allocated {n} times");
    assert_eq!((cycles, transitions, gone), (667, 20, 0));
    assert!(last_t_s > 0.19, "{last_t_s}");
}

#[test]
fn playout_buffer_steady_state_allocates_nothing() {
    use teleop::playout::{Playout, PlayoutSettings, Stamp};
    const MS: u64 = 1_000_000;
    let mut p: Playout<[f64; 4]> = Playout::new(PlayoutSettings::default(), MS);
    // Jittery arrivals (0..30 ms), a reordered pair and a duplicate now and then, a 300 ms
    // burst (an outage's backlog) and the buffer's overflow: nothing may allocate.
    let delay = |k: u64| 1 + (k.wrapping_mul(2_654_435_761) % 30);
    let mut pending: Vec<(u64, u64)> = (0..20_000u64)
        .map(|k| (k * MS + delay(k) * MS, k))
        .collect();
    pending.extend((20_000..20_700u64).map(|k| (20_900 * MS, k)));
    pending.push((5_000 * MS, 4_000)); // reordered: older than what was applied
    pending.push((6_000 * MS + 1, 6_000)); // a duplicate of an in-time one
    pending.sort_unstable();
    let (mut released, mut next) = (0u64, 0usize);
    let n = allocations_during(|| {
        for tick in 0..21_000u64 {
            let now = tick * MS;
            while next < pending.len() && pending[next].0 <= now {
                let (at, k) = pending[next];
                // The delivery excess above the fastest (1 ms) delay.
                let stamp = Stamp {
                    seq: k,
                    sent_ns: k * MS,
                    excess_ns: at.saturating_sub(k * MS + MS),
                };
                p.push([k as f64; 4], stamp, at);
                next += 1;
            }
            if p.tick(now, 40 * MS).is_some() {
                released += 1;
            }
        }
    });
    assert_eq!(n, 0, "the playout buffer allocated {n} times");
    let s = p.stats();
    assert!(released > 15_000, "{released}");
    assert!(s.delay_ms_max > 20.0, "{s:?}");
    assert!(s.dropped_reordered >= 2, "{s:?}");
    assert!(s.overflowed > 0, "{s:?}");
}
