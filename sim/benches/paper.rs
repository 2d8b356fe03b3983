//! Criterion benchmarks of the whole `sim paper` job: the studies alone, and the binary end
//! to end (studies, JSON, Markdown and six SVG plots written to a temporary directory).
#![allow(missing_docs)]

use std::process::Command;
use std::time::Duration;

use criterion::{Criterion, criterion_group, criterion_main};
use sim::StudyParams;

fn bench(c: &mut Criterion) {
    let mut g = c.benchmark_group("sim_paper");
    g.sample_size(10).measurement_time(Duration::from_secs(20));
    let params = StudyParams::paper();
    g.bench_function("studies_only", |b| {
        b.iter(|| sim::report::run_paper(&params, false, &mut |_, _| {}).map(|r| r.0.fig5.nu_after))
    });
    let out = std::env::temp_dir().join(format!("sim-bench-{}", std::process::id()));
    let out_s = out.display().to_string();
    g.bench_function("cli_end_to_end", |b| {
        b.iter(|| {
            let status = Command::new(env!("CARGO_BIN_EXE_sim"))
                .args(["paper", "--quiet", "--out", &out_s])
                .status()
                .map(|s| s.success());
            assert!(matches!(status, Ok(true)), "sim paper failed");
        })
    });
    g.finish();
    let _ = std::fs::remove_dir_all(&out);
}

criterion_group!(benches, bench);
criterion_main!(benches);
