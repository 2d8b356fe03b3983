//! Optional real-time settings for the control thread: SCHED_FIFO, mlockall, CPU pinning.

use std::fmt;
use std::io;

use serde::{Deserialize, Serialize};

use super::RtError;

/// Real-time settings read from a station's config file; everything is off by default.
///
/// ```
/// use station_runtime::rt::RtSettings;
///
/// let s: RtSettings = serde_json::from_str(r#"{"fifo_priority": 80, "cpus": [1]}"#).unwrap();
/// assert_eq!(s.fifo_priority, Some(80));
/// assert!(!s.lock_memory);
/// assert!(serde_json::from_str::<RtSettings>(r#"{"fifo_prio": 80}"#).is_err());
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RtSettings {
    /// SCHED_FIFO priority (1..=99) for the control thread; `None` keeps normal scheduling.
    pub fifo_priority: Option<u8>,
    /// Lock all current and future memory of the process (`mlockall(MCL_CURRENT|MCL_FUTURE)`).
    pub lock_memory: bool,
    /// CPUs to pin the control thread to; empty keeps the inherited affinity.
    pub cpus: Vec<usize>,
}

impl RtSettings {
    /// Whether any setting is requested.
    #[must_use]
    pub fn is_default(&self) -> bool {
        self == &Self::default()
    }
}

/// Which real-time setting a warning is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
#[non_exhaustive]
pub enum RtSetting {
    /// SCHED_FIFO priority.
    FifoPriority,
    /// mlockall.
    LockMemory,
    /// CPU affinity.
    CpuAffinity,
}

impl RtSetting {
    /// Lower-case name, as used in logs.
    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Self::FifoPriority => "fifo_priority",
            Self::LockMemory => "lock_memory",
            Self::CpuAffinity => "cpus",
        }
    }
}

impl fmt::Display for RtSetting {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A real-time setting that the OS refused; the station logs it and runs on without it.
#[derive(Debug)]
pub struct RtWarning {
    /// The setting that was not applied.
    pub setting: RtSetting,
    /// Why.
    pub error: RtError,
}

impl fmt::Display for RtWarning {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "real-time setting `{}` not applied, running without it: {}",
            self.setting, self.error
        )
    }
}

fn os_error(op: &'static str, hint: &'static str, source: io::Error) -> RtError {
    match source.kind() {
        io::ErrorKind::PermissionDenied => RtError::PermissionDenied { op, hint, source },
        io::ErrorKind::Unsupported => RtError::Unsupported { op },
        _ => RtError::Os { op, source },
    }
}

/// Switches the **calling** thread to SCHED_FIFO at `priority`.
///
/// Fails with [`RtError::InvalidPriority`] outside the OS range (1..=99 on Linux) and with
/// [`RtError::PermissionDenied`] without root, CAP_SYS_NICE or a sufficient RLIMIT_RTPRIO.
pub(crate) fn set_fifo_priority(priority: u8) -> Result<(), RtError> {
    let (min, max) = rt_sys::fifo_priority_range();
    let p = i32::from(priority);
    if p < min || p > max {
        return Err(RtError::InvalidPriority { priority, min, max });
    }
    rt_sys::set_fifo_priority(p).map_err(|e| {
        os_error(
            "pthread_setschedparam(SCHED_FIFO)",
            "run as root, grant CAP_SYS_NICE (docker: --cap-add SYS_NICE) or raise RLIMIT_RTPRIO",
            e,
        )
    })
}

/// Locks all current and future pages of the process in RAM (process-wide).
pub(crate) fn lock_memory() -> Result<(), RtError> {
    rt_sys::lock_all_memory().map_err(|e| {
        os_error(
            "mlockall(MCL_CURRENT|MCL_FUTURE)",
            "run as root, grant CAP_IPC_LOCK or raise RLIMIT_MEMLOCK (ulimit -l)",
            e,
        )
    })
}

/// Pins the **calling** thread to `cpus`.
///
/// Fails with [`RtError::EmptyCpuSet`] for an empty list and [`RtError::InvalidCpu`] for an
/// index the OS cannot represent; the OS rejects CPUs that are offline or outside the container's
/// cpuset with [`RtError::Os`] (EINVAL).
pub(crate) fn pin_to_cpus(cpus: &[usize]) -> Result<(), RtError> {
    if cpus.is_empty() {
        return Err(RtError::EmptyCpuSet);
    }
    if let Some(&cpu) = cpus.iter().find(|&&c| c >= rt_sys::CPU_SET_CAPACITY) {
        return Err(RtError::InvalidCpu {
            cpu,
            capacity: rt_sys::CPU_SET_CAPACITY,
        });
    }
    rt_sys::set_affinity(cpus).map_err(|e| {
        os_error(
            "sched_setaffinity",
            "the CPU list must be within the process's allowed cpuset",
            e,
        )
    })
}

/// CPUs the calling thread may run on.
pub fn current_cpus() -> Result<Vec<usize>, RtError> {
    rt_sys::current_affinity().map_err(|e| os_error("sched_getaffinity", "", e))
}

/// Applies every requested setting to the **calling** thread (call it first thing on the control
/// thread) and returns one warning per setting the OS refused. The caller logs each warning
/// (`tracing::warn!("{w}")`) and carries on: a refused setting never stops the station.
///
/// Memory locking comes last, so that a refused priority does not leave memory locked for
/// nothing being the only effect.
pub fn apply_rt_settings(settings: &RtSettings) -> Vec<RtWarning> {
    let mut warnings = Vec::new();
    if !settings.cpus.is_empty() {
        if let Err(error) = pin_to_cpus(&settings.cpus) {
            warnings.push(RtWarning {
                setting: RtSetting::CpuAffinity,
                error,
            });
        }
    }
    if let Some(priority) = settings.fifo_priority {
        if let Err(error) = set_fifo_priority(priority) {
            warnings.push(RtWarning {
                setting: RtSetting::FifoPriority,
                error,
            });
        }
    }
    if settings.lock_memory {
        if let Err(error) = lock_memory() {
            warnings.push(RtWarning {
                setting: RtSetting::LockMemory,
                error,
            });
        }
    }
    warnings
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn default_settings_apply_without_warnings() {
        assert!(apply_rt_settings(&RtSettings::default()).is_empty());
        assert!(RtSettings::default().is_default());
    }

    #[test]
    fn invalid_priority_is_a_typed_error() {
        assert!(matches!(
            set_fifo_priority(0),
            Err(RtError::InvalidPriority { priority: 0, .. })
        ));
        let w = apply_rt_settings(&RtSettings {
            fifo_priority: Some(200),
            ..RtSettings::default()
        });
        assert_eq!(w.len(), 1);
        assert_eq!(w[0].setting, RtSetting::FifoPriority);
        assert!(w[0].to_string().contains("fifo_priority"), "{}", w[0]);
    }

    #[test]
    fn bad_cpu_lists_are_typed_errors() {
        assert!(matches!(pin_to_cpus(&[]), Err(RtError::EmptyCpuSet)));
        assert!(matches!(
            pin_to_cpus(&[usize::MAX]),
            Err(RtError::InvalidCpu { .. })
        ));
    }

    #[cfg(target_os = "linux")]
    #[test]
    fn pinning_to_an_allowed_cpu_works_on_a_fresh_thread() {
        std::thread::spawn(|| {
            let allowed = current_cpus().unwrap();
            let first = allowed[0];
            pin_to_cpus(&[first]).unwrap();
            assert_eq!(current_cpus().unwrap(), vec![first]);
        })
        .join()
        .unwrap();
    }

    #[test]
    fn config_rejects_unknown_fields_and_defaults_off() {
        let s: RtSettings = serde_json::from_str("{}").unwrap();
        assert_eq!(s, RtSettings::default());
        assert!(serde_json::from_str::<RtSettings>(r#"{"lock_memroy": true}"#).is_err());
    }
}
