//! Finding the processes to stall, from `/proc`.

use std::fs;

use crate::spec::comm_prefix;

/// A process found by name.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct Candidate {
    pub(crate) pid: u32,
    pub(crate) name: String,
}

/// Name and state of a process, from the contents of `/proc/PID/stat`: `PID (COMM) S ...`.
/// COMM may itself contain spaces and parentheses, so it runs to the *last* `)`.
pub(crate) fn parse_stat(stat: &[u8]) -> Option<(&[u8], u8)> {
    let open = stat.iter().position(|&b| b == b'(')?;
    let close = stat.iter().rposition(|&b| b == b')')?;
    if close < open {
        return None;
    }
    let state = *stat.get(close + 2)?;
    Some((&stat[open + 1..close], state))
}

/// State letter of process `pid` (`R`, `S`, `T`, ...), if it exists.
#[cfg(test)]
pub(crate) fn state_of(pid: u32) -> Option<u8> {
    let stat = fs::read(format!("/proc/{pid}/stat")).ok()?;
    parse_stat(&stat).map(|(_, state)| state)
}

/// Processes whose name equals one of `names` (on the first 15 bytes, as the kernel keeps
/// them), that are not already stopped, traced or dead, and whose pid is not in `exclude`
/// nor 1. Processes that vanish while being read are skipped; an unreadable `/proc` gives
/// no candidates.
pub(crate) fn find(names: &[String], exclude: &[u32]) -> Vec<Candidate> {
    let wanted: Vec<&[u8]> = names.iter().map(|n| comm_prefix(n)).collect();
    let Ok(dir) = fs::read_dir("/proc") else {
        return Vec::new();
    };
    let mut found = Vec::new();
    for entry in dir.flatten() {
        let Some(pid) = entry
            .file_name()
            .to_str()
            .and_then(|s| s.parse::<u32>().ok())
        else {
            continue;
        };
        if pid <= 1 || exclude.contains(&pid) {
            continue;
        }
        let Ok(stat) = fs::read(format!("/proc/{pid}/stat")) else {
            continue;
        };
        let Some((comm, state)) = parse_stat(&stat) else {
            continue;
        };
        // T: stopped (maybe by someone else, whom a SIGCONT would overrule), t: traced,
        // Z/X: dead.
        if matches!(state, b'T' | b't' | b'Z' | b'X') {
            continue;
        }
        if wanted.contains(&comm) {
            found.push(Candidate {
                pid,
                name: String::from_utf8_lossy(comm).into_owned(),
            });
        }
    }
    found
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stat_lines_parse_even_with_odd_names() {
        assert_eq!(
            parse_stat(b"123 (master-station) S 1 123 123 0"),
            Some((&b"master-station"[..], b'S'))
        );
        assert_eq!(
            parse_stat(b"9 (a) b (c)) T 1"),
            Some((&b"a) b (c)"[..], b'T'))
        );
        assert_eq!(parse_stat(b"garbage"), None);
        assert_eq!(parse_stat(b"1 (x)"), None);
    }

    #[test]
    fn own_process_is_found_only_when_not_excluded() {
        let me = std::process::id();
        let stat = fs::read(format!("/proc/{me}/stat")).expect("own stat");
        let (comm, _) = parse_stat(&stat).expect("own stat parses");
        let name = String::from_utf8_lossy(comm).into_owned();
        assert!(
            find(std::slice::from_ref(&name), &[])
                .iter()
                .any(|c| c.pid == me)
        );
        assert!(!find(&[name], &[me]).iter().any(|c| c.pid == me));
        assert_eq!(state_of(me).map(|s| s != b'T'), Some(true));
    }
}
