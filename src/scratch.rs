//! Scratch files: the temporary siblings a verb writes before renaming its output into place
//! (`.NAME.<tag>-PID…`, named after the process that writes them) → removed on the next run when that
//! process is dead (a kill, a power cut), never while it runs.

use std::path::{Path, PathBuf};

/// The temporary sibling of `output` for this process: `.NAME.<tag>-PID<suffix>`.
#[must_use]
pub fn sibling(output: &Path, tag: &str, suffix: &str) -> PathBuf {
    let name = output
        .file_name()
        .map_or_else(|| "out".into(), |n| n.to_string_lossy().into_owned());
    output.with_file_name(format!(".{name}.{tag}-{}{suffix}", std::process::id()))
}

/// Whether the process `pid` is alive. Read from `/proc` (Linux); where that cannot tell (no `/proc`), every
/// process counts as alive, so nothing of a running process is ever removed.
#[must_use]
pub(crate) fn alive(pid: u32) -> bool {
    let proc_root = Path::new("/proc");
    if !proc_root.join("self").exists() {
        return true;
    }
    proc_root.join(pid.to_string()).exists()
}

/// Removes the temporary siblings of `output` (files or directories, see [`sibling`]) left by dead processes;
/// returns the paths removed. Errors are ignored: a leftover that cannot be removed is no reason to fail.
pub(crate) fn remove_dead(output: &Path, tag: &str, suffix: &str) -> Vec<PathBuf> {
    let Some(name) = output.file_name().map(|n| n.to_string_lossy().into_owned()) else {
        return Vec::new();
    };
    let parent = match output.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    let prefix = format!(".{name}.{tag}-");
    let Ok(entries) = std::fs::read_dir(parent) else {
        return Vec::new();
    };
    let mut removed = Vec::new();
    for entry in entries.flatten() {
        let file_name = entry.file_name();
        let Some(pid) = file_name
            .to_str()
            .and_then(|n| n.strip_prefix(&prefix))
            .and_then(|rest| rest.strip_suffix(suffix))
            .and_then(|pid| pid.parse::<u32>().ok())
        else {
            continue;
        };
        if pid == std::process::id() || alive(pid) {
            continue;
        }
        let path = entry.path();
        let gone = if path.is_dir() {
            std::fs::remove_dir_all(&path)
        } else {
            std::fs::remove_file(&path)
        };
        if gone.is_ok() {
            tracing::info!(path = %path.display(), pid, "removed a leftover of a process that is gone");
            removed.push(path);
        }
    }
    removed.sort();
    removed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn leftovers_of_dead_processes_go_and_those_of_live_ones_stay() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("ds");
        // PID 1 is alive on every Unix; a PID above the kernel's maximum (4,194,304) never is.
        let live = dir.path().join(".ds.partial-1");
        let dead = dir.path().join(".ds.partial-99999999");
        let other = dir.path().join(".other.partial-99999999");
        let mine = sibling(&out, "partial", "");
        for d in [&live, &dead, &other, &mine] {
            std::fs::create_dir(d).unwrap();
            std::fs::write(d.join("x"), b"x").unwrap();
        }
        assert!(alive(1));
        assert!(!alive(99_999_999));
        assert_eq!(remove_dead(&out, "partial", ""), vec![dead.clone()]);
        assert!(live.exists() && other.exists() && mine.exists() && !dead.exists());
    }
}
