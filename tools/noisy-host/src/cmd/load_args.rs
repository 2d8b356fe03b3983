//! The load options `run` and `load` share, and how they combine with `--profile`.

use clap::error::ErrorKind;
use clap::{CommandFactory, ValueEnum};
use noisy_host::{
    LoadSpec, MAX_EVERY_MS, MAX_HOGS, MAX_RATE_HZ, MAX_STALL_MS, MAX_STEAL_BURST_MS, MIN_EVERY_MS,
    MsRange, Profile,
};

/// `--profile` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum ProfileArg {
    /// No load: only the probe runs (the side-by-side baseline).
    Quiet,
    /// One hog per CPU at duty 0.5, plus steal bursts of 2..25 ms every ~200 ms on every CPU.
    Noisy,
    /// noisy plus 5..40 ms stalls of master-station or slave-station every ~3 s.
    Hostile,
}

impl From<ProfileArg> for Profile {
    fn from(p: ProfileArg) -> Self {
        match p {
            ProfileArg::Quiet => Self::Quiet,
            ProfileArg::Noisy => Self::Noisy,
            ProfileArg::Hostile => Self::Hostile,
        }
    }
}

/// The load options. Everything is off unless given or set by `--profile`; options given
/// explicitly override the profile's.
#[derive(Debug, Clone, clap::Args)]
#[command(next_help_heading = "Load options")]
pub(crate) struct LoadArgs {
    /// Start from a preset; options given explicitly override its values.
    /// quiet: no load (the probe still runs).
    /// noisy: --hogs <CPUs> --hog-duty 0.5 --steal --steal-ms 2..25 --steal-every-ms 200.
    /// hostile: noisy plus --stall master-station,slave-station --stall-ms 5..40
    /// --stall-every-ms 3000.
    #[arg(long, value_enum, value_name = "NAME")]
    profile: Option<ProfileArg>,

    /// CPU contention: N busy threads at normal priority (SCHED_OTHER, this process's nice)
    /// spinning on arithmetic, 0..=256; 0 turns them off [noisy, hostile: one per CPU]
    #[arg(long, value_name = "N",
          value_parser = clap::value_parser!(u32).range(0..=i64::from(MAX_HOGS)))]
    hogs: Option<u32>,

    /// Fraction of every 10 ms each hog is busy, 0 < F <= 1; it sleeps the rest
    /// [default: 1; noisy, hostile: 0.5]
    #[arg(long, value_name = "F", value_parser = parse_duty)]
    hog_duty: Option<f64>,

    /// Emulated hypervisor steal: one thread per CPU, pinned to it, at SCHED_FIFO 99 (normal
    /// priority, with a warning, if refused), that sleeps a random pause (exponential, mean
    /// --steal-every-ms) then spins for a random burst (uniform in --steal-ms); while a burst
    /// runs, nothing else runs on that CPU [noisy, hostile: on]
    #[arg(long, overrides_with = "no_steal")]
    steal: bool,

    /// Turn steal off (e.g. to take it out of a profile)
    #[arg(long, overrides_with = "steal")]
    no_steal: bool,

    /// Length of one steal burst in milliseconds, uniform in MIN..MAX, 0 <= MIN <= MAX <= 1000
    /// (a single number N means N..N) [default: 2..25]
    #[arg(long, value_name = "MIN..MAX", value_parser = parse_steal_ms)]
    steal_ms: Option<MsRange>,

    /// Mean pause between two steal bursts on one CPU in milliseconds (exponentially
    /// distributed), >= 1 and >= the mean burst, so that steal holds a CPU at most half of
    /// the time [default: 200]
    #[arg(long, value_name = "MS", value_parser = parse_every_ms)]
    steal_every_ms: Option<f64>,

    /// Stall whole processes: every random pause (exponential, mean --stall-every-ms) pick one
    /// running process whose name (/proc/PID/comm, compared on its first 15 characters) is
    /// one of NAMEs, SIGSTOP it, wait a random time (uniform in --stall-ms), SIGCONT it.
    /// Never this process, its CMD, or PID 1 [hostile: master-station,slave-station]
    #[arg(
        long,
        value_name = "NAME[,NAME...]",
        value_delimiter = ',',
        overrides_with = "no_stall"
    )]
    stall: Option<Vec<String>>,

    /// Turn stalls off (e.g. to take them out of a profile)
    #[arg(long, overrides_with = "stall")]
    no_stall: bool,

    /// Length of one stall in milliseconds, uniform in MIN..MAX, 0 <= MIN <= MAX <= 60000
    /// (a single number N means N..N) [default: 5..40]
    #[arg(long, value_name = "MIN..MAX", value_parser = parse_stall_ms)]
    stall_ms: Option<MsRange>,

    /// Mean pause between two stalls in milliseconds (exponentially distributed), >= 1
    /// [default: 3000]
    #[arg(long, value_name = "MS", value_parser = parse_every_ms)]
    stall_every_ms: Option<f64>,

    /// Seed of every random pause and length, an unsigned 64-bit integer (the same seed draws
    /// the same sequence) [default: from the clock; the report prints the one used]
    #[arg(long, value_name = "N")]
    seed: Option<u64>,

    /// Rate of the probe in Hz, 1..=20000, or 0 for no probe: a bare sleep loop at normal
    /// priority (clock_nanosleep to absolute deadlines) whose lateness under the load is
    /// reported [default: 1000]
    #[arg(long, value_name = "HZ",
          value_parser = clap::value_parser!(u32).range(0..=i64::from(MAX_RATE_HZ)))]
    probe_rate_hz: Option<u32>,
}

fn parse_duty(s: &str) -> Result<f64, String> {
    let f: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a number"))?;
    if f.is_finite() && f > 0.0 && f <= 1.0 {
        Ok(f)
    } else {
        Err(format!(
            "{s} is not in (0, 1] (the busy fraction of every 10 ms)"
        ))
    }
}

fn parse_ms_range(s: &str, field: &'static str, limit_ms: f64) -> Result<MsRange, String> {
    let range: MsRange = s
        .parse()
        .map_err(|e: noisy_host::LoadError| e.to_string())?;
    range.check(field, limit_ms).map_err(|e| e.to_string())?;
    Ok(range)
}

fn parse_steal_ms(s: &str) -> Result<MsRange, String> {
    parse_ms_range(s, "steal_ms", MAX_STEAL_BURST_MS)
}

fn parse_stall_ms(s: &str) -> Result<MsRange, String> {
    parse_ms_range(s, "stall_ms", MAX_STALL_MS)
}

fn parse_every_ms(s: &str) -> Result<f64, String> {
    let ms: f64 = s
        .trim()
        .parse()
        .map_err(|_| format!("{s:?} is not a number of milliseconds"))?;
    if ms.is_finite() && (MIN_EVERY_MS..=MAX_EVERY_MS).contains(&ms) {
        Ok(ms)
    } else {
        Err(format!(
            "{s} ms is not in {MIN_EVERY_MS}..={MAX_EVERY_MS} ms"
        ))
    }
}

impl LoadArgs {
    /// The spec these options ask for: the profile's (or no load), overridden by every option
    /// given. An option that would have no effect (`--hog-duty` without hogs, `--steal-ms`
    /// without steal, `--stall-ms` without stall names) is an error, not silently ignored.
    fn spec(&self) -> Result<LoadSpec, String> {
        let mut spec = self
            .profile
            .map_or_else(LoadSpec::default, |p| LoadSpec::for_profile(p.into()));
        if let Some(n) = self.hogs {
            spec.hogs = n;
        }
        if let Some(f) = self.hog_duty {
            spec.hog_duty = f;
        }
        if self.steal {
            spec.steal = true;
        }
        if self.no_steal {
            spec.steal = false;
        }
        if let Some(r) = self.steal_ms {
            spec.steal_ms = r;
        }
        if let Some(ms) = self.steal_every_ms {
            spec.steal_every_ms = ms;
        }
        if let Some(names) = &self.stall {
            spec.stall.clone_from(names);
        }
        if self.no_stall {
            spec.stall.clear();
        }
        if let Some(r) = self.stall_ms {
            spec.stall_ms = r;
        }
        if let Some(ms) = self.stall_every_ms {
            spec.stall_every_ms = ms;
        }
        if let Some(seed) = self.seed {
            spec.seed = Some(seed);
        }
        if let Some(hz) = self.probe_rate_hz {
            spec.probe_rate_hz = hz;
        }
        if self.hog_duty.is_some() && spec.hogs == 0 {
            return Err(
                "--hog-duty has no effect without --hogs N (N > 0) or a profile \
                        that starts hogs"
                    .to_owned(),
            );
        }
        if (self.steal_ms.is_some() || self.steal_every_ms.is_some()) && !spec.steal {
            return Err(
                "--steal-ms and --steal-every-ms have no effect without --steal \
                        (or a profile that turns it on)"
                    .to_owned(),
            );
        }
        if (self.stall_ms.is_some() || self.stall_every_ms.is_some()) && spec.stall.is_empty() {
            return Err(
                "--stall-ms and --stall-every-ms have no effect without --stall \
                        NAME[,NAME...] (or the hostile profile)"
                    .to_owned(),
            );
        }
        spec.check().map_err(|e| e.to_string())?;
        Ok(spec)
    }

    /// [`LoadArgs::spec`], or a usage error (message, usage line, exit code 2) for
    /// `subcommand`.
    pub(crate) fn spec_or_exit(&self, subcommand: &str) -> LoadSpec {
        self.spec().unwrap_or_else(|message| {
            let mut cli = crate::Cli::command();
            let sub = cli.find_subcommand_mut(subcommand).cloned();
            let mut cmd = sub
                .unwrap_or(cli)
                .bin_name(format!("noisy-host {subcommand}"));
            cmd.error(ErrorKind::ArgumentConflict, message).exit()
        })
    }
}
