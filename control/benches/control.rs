//! Criterion benchmarks of the per-step math: the TMI with its analytic gradient for the
//! paper's 2x4 master Jacobian, and one full master control step.
#![allow(missing_docs)]

use control::nalgebra::SVector;
use control::{MasterController, MasterGains, Registration, paper, tmi};
use criterion::{Criterion, black_box, criterion_group, criterion_main};
use protocol::NullSpaceLaw;

fn bench(c: &mut Criterion) {
    let master = paper::master();
    let slave = paper::slave();
    let q = SVector::from(paper::MASTER_Q0);
    let theta = SVector::<f64, 2>::new(-0.0062, 0.3826);
    let kp = Some(20.0);
    let slave_me = slave.ellipsoid(&theta, kp).me;
    let reg = Registration::identity();

    // From joint angles: kinematics (4 sin/cos), penalty (4 exp), ellipsoid, nu, d nu/dq.
    c.bench_function("tmi_nu_and_gradient_2x4_from_q", |b| {
        b.iter(|| {
            let e = master.ellipsoid(black_box(&q), kp);
            tmi(&master, &e, black_box(&slave_me), &reg, 1.0)
        })
    });
    // Given the penalised Jacobian the control step already has: nu and d nu/dq alone.
    let e = master.ellipsoid(&q, kp);
    c.bench_function("tmi_nu_and_gradient_2x4_given_jacobian", |b| {
        b.iter(|| tmi(&master, black_box(&e), black_box(&slave_me), &reg, 1.0))
    });
    c.bench_function("kinematics_and_penalty_2x4", |b| {
        b.iter(|| master.ellipsoid(black_box(&q), kp))
    });

    let ctl = MasterController::new(master, MasterGains::paper(), reg, NullSpaceLaw::Tmi);
    let qd = SVector::<f64, 4>::new(0.05, -0.02, 0.08, 0.01);
    c.bench_function("master_control_step_tmi", |b| {
        b.iter(|| ctl.compute(black_box(&q), black_box(&qd), Some(black_box(&slave_me))))
    });
    let ctl_y = MasterController::new(master, MasterGains::paper(), reg, NullSpaceLaw::Yoshikawa);
    c.bench_function("master_control_step_yoshikawa", |b| {
        b.iter(|| ctl_y.compute(black_box(&q), black_box(&qd), Some(black_box(&slave_me))))
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
