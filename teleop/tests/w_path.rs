//! Both control cores on simulated devices, in one process with no network: the paper's
//! redundant master under the simulated operator drives the slave along the whole W path (one
//! lap, 49 s of simulated time at 1 kHz, about a second of real time) in each null-space law.
#![allow(clippy::unwrap_used)]

use control::Path;
use protocol::NullSpaceLaw;
use protocol::TeleopState;
use teleop::pair::{
    LoopbackPair, SLAVE_START_M, master_params, paper_master, paper_slave, slave_params,
};

/// What one lap showed.
struct Lap {
    pair: LoopbackPair<4>,
    ticks: usize,
    both_enabled: usize,
    tracking_max_m: f64,
    /// Largest distance between the slave's end-effector and the master's setpoint while both
    /// were ENABLED, m.
    follow_max_m: f64,
}

/// One lap of the W path, from start-up: the slave first aligns from its start to the path
/// start at 5 cm/s. Returns the lap, the path length and the time the run should take (lap
/// plus alignment), s; it runs at most 5 s longer.
fn one_lap(law: NullSpaceLaw) -> (Lap, f64, f64) {
    let path = Path::w_path();
    let length = path.length();
    let start = path.start();
    let align_s = (start.x - SLAVE_START_M[0]).hypot(start.y - SLAVE_START_M[1]) / 0.05;
    let lap_s = length / 0.02 + align_s;
    let master = paper_master(&master_params(1000, law), path).unwrap();
    let slave = paper_slave(&slave_params(1000), SLAVE_START_M).unwrap();
    let mut lap = Lap {
        pair: LoopbackPair::new(master, slave, 1000),
        ticks: 0,
        both_enabled: 0,
        tracking_max_m: 0.0,
        follow_max_m: 0.0,
    };
    let limit = ((lap_s + 5.0) * 1e3) as usize;
    while lap.pair.master.travelled_m() < length && lap.ticks < limit {
        let step = lap.pair.step();
        lap.ticks += 1;
        if step.master.state == TeleopState::Enabled && step.slave.state == TeleopState::Enabled {
            lap.both_enabled += 1;
            lap.tracking_max_m = lap.tracking_max_m.max(step.slave.tracking_error_m);
            let sp = step.master.setpoint.position_m;
            let d = (step.slave.ee[0] - sp[0]).hypot(step.slave.ee[1] - sp[1]);
            lap.follow_max_m = lap.follow_max_m.max(d);
        }
    }
    (lap, length, lap_s)
}

#[test]
fn the_master_drives_the_slave_along_the_w_path_in_each_law() {
    let mut nu_mean = Vec::new();
    for law in [NullSpaceLaw::Tmi, NullSpaceLaw::Yoshikawa] {
        let (lap, length, lap_s) = one_lap(law);
        let m = &lap.pair.master;
        let s = &lap.pair.slave;
        let nu = m.stats.nu.summary();
        println!(
            "{law:?}: {} ticks ({:.1} s, expected {lap_s:.1} s), both ENABLED {} ticks, travelled \
             {:.3} m of {length:.3} m, tracking max {:.3} mm, slave vs setpoint max {:.3} mm, \
             TMI mean {:.4} max {:.4}, work {:.3} J",
            lap.ticks,
            lap.ticks as f64 * 1e-3,
            lap.both_enabled,
            m.travelled_m(),
            lap.tracking_max_m * 1e3,
            lap.follow_max_m * 1e3,
            nu.mean,
            nu.max,
            m.stats.work_j,
        );
        // The whole lap, the alignment at start at most 2 s slower than its speed limit, and
        // ENABLED for the lap.
        assert!(m.travelled_m() >= length, "{law:?}: {}", m.travelled_m());
        assert!(
            lap.ticks as f64 * 1e-3 <= lap_s + 2.0,
            "{law:?}: {}",
            lap.ticks
        );
        assert!(
            lap.both_enabled as f64 >= 0.98 * length / 0.02 * 1e3,
            "{law:?}: both ENABLED {} ticks for a {:.1} s lap",
            lap.both_enabled,
            length / 0.02
        );
        // A perfect link: no HOLD, no fault, no controller error, no IK failure.
        assert_eq!(m.stats.hold.entries, 0, "{law:?}");
        assert_eq!(s.hold.counts.entries, 0, "{law:?}");
        assert_eq!(m.machine().state(), TeleopState::Enabled, "{law:?}");
        assert_eq!(s.machine().state(), TeleopState::Enabled, "{law:?}");
        assert_eq!(m.stats.control_errors, 0, "{law:?}");
        assert_eq!(s.ik_failures, 0, "{law:?}");
        // The slave's PD follows a command moving at about 2 cm/s.
        assert!(lap.tracking_max_m < 3e-3, "{law:?}: {}", lap.tracking_max_m);
        assert!(lap.follow_max_m < 3e-3, "{law:?}: {}", lap.follow_max_m);
        assert!(nu.mean.is_finite() && nu.mean > 0.0, "{law:?}: {nu:?}");
        nu_mean.push(nu.mean);
    }
    // The TMI law keeps the index lower than the Yoshikawa law along the same path.
    assert!(
        nu_mean[0] < nu_mean[1],
        "TMI mean with the TMI law {:.4}, with the Yoshikawa law {:.4}",
        nu_mean[0],
        nu_mean[1]
    );
}
