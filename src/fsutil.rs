//! Output files are written to a temporary sibling and renamed, so a reader
//! (or a crash) never sees half a file under the final name.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result};

pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let parent = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let name = path.file_name().with_context(|| format!("{} has no file name", path.display()))?;
    let tmp = parent.join(format!(".{}.tmp-{}", name.to_string_lossy(), std::process::id()));
    let mut f = fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    f.write_all(bytes).and_then(|_| f.sync_all()).with_context(|| format!("writing {}", tmp.display()))?;
    fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))
}

/// A file that names the process (host and pid) doing something that one
/// process at a time must do: train a folder, synthesize a data set.
/// Created atomically, removed on drop; a lock left by a process that died
/// on this host is taken over.
pub struct ProcessLock(PathBuf);

/// Who holds a lock that could not be taken: a live process, or one on
/// another host.
#[derive(Debug)]
pub struct Held {
    pub lock: PathBuf,
    pub host: String,
    pub pid: String,
}

impl std::fmt::Display for Held {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "host {}, pid {}, {}; if that process is gone, remove the file", self.host, self.pid, self.lock.display())
    }
}

impl ProcessLock {
    /// The lock at `path`, or `Ok(Err(held))` when another process has it.
    pub fn take(path: &Path) -> Result<std::result::Result<Self, Held>> {
        let me = format!("{} {}", hostname(), std::process::id());
        for _ in 0..2 {
            match fs::OpenOptions::new().write(true).create_new(true).open(path) {
                Ok(mut f) => {
                    f.write_all(me.as_bytes()).with_context(|| format!("writing {}", path.display()))?;
                    return Ok(Ok(Self(path.to_path_buf())));
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let holder = fs::read_to_string(path).unwrap_or_default();
                    let (host, pid) = holder.trim().rsplit_once(' ').unwrap_or(("", ""));
                    let alive = pid.parse::<i32>().is_ok_and(process_alive);
                    if host == hostname() && !alive {
                        let _ = fs::remove_file(path);
                        continue;
                    }
                    return Ok(Err(Held { lock: path.to_path_buf(), host: host.to_string(), pid: pid.to_string() }));
                }
                Err(e) => return Err(e).with_context(|| format!("creating {}", path.display())),
            }
        }
        anyhow::bail!("{}: could not take the lock", path.display())
    }
}

impl Drop for ProcessLock {
    fn drop(&mut self) {
        let _ = fs::remove_file(&self.0);
    }
}

/// Whether process `pid` runs on this host; a zombie (exited, not yet
/// reaped) does not.
fn process_alive(pid: i32) -> bool {
    // SAFETY: signal 0 only asks whether the process exists.
    if unsafe { libc::kill(pid, 0) } != 0 {
        return false;
    }
    // /proc/PID/stat: "pid (comm) S ...", the state after the last ')'.
    match fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => stat.rsplit_once(')').and_then(|(_, rest)| rest.split_whitespace().next()) != Some("Z"),
        Err(_) => true,
    }
}

fn hostname() -> String {
    fs::read_to_string("/proc/sys/kernel/hostname").or_else(|_| std::env::var("HOSTNAME")).map(|h| h.trim().to_string()).unwrap_or_else(|_| "localhost".into())
}
