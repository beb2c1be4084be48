//! Output files are written to a temporary sibling and renamed, so a reader
//! (or a crash) never sees half a file under the final name.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::time::{Duration, SystemTime};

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

/// How often a lock's holder refreshes its heartbeat (the lock file's
/// modification time), and how old a heartbeat must be for the lock to be
/// stale whoever holds it: a node that died, was fenced or lost its
/// network cannot refresh, so after `LOCK_STALE_AFTER` its work is taken
/// over from another host. A holder paused longer than that (a suspended
/// job) whose lock was taken finds it gone at its next heartbeat and exits
/// (status 1) without saving.
pub const LOCK_HEARTBEAT: Duration = Duration::from_secs(5);
pub const LOCK_STALE_AFTER: Duration = Duration::from_secs(60);

/// A file that names the process (host, pid and a token of this taking)
/// doing something that one process at a time must do: train a folder,
/// synthesize a data set. Created atomically (`O_EXCL`), kept alive by a
/// heartbeat thread, removed on drop. A lock is stale when its process
/// died (this host) or its heartbeat is older than [`LOCK_STALE_AFTER`]
/// (another host); taking a stale lock goes through a second, short-lived
/// `.takeover` file, so of many processes that find it stale at once
/// exactly one wins.
pub struct ProcessLock {
    path: PathBuf,
    token: String,
    stop: Option<mpsc::Sender<()>>,
    beat: Option<std::thread::JoinHandle<()>>,
}

/// Who holds a lock that could not be taken: a live process, or one on
/// another host whose heartbeat is fresh.
#[derive(Debug)]
pub struct Held {
    pub lock: PathBuf,
    pub host: String,
    pub pid: String,
    /// Seconds since its heartbeat (None: unreadable).
    pub heartbeat_age_s: Option<f64>,
}

impl std::fmt::Display for Held {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "host {}, pid {}", self.host, self.pid)?;
        if self.host == hostname() {
            return write!(f, ", {}; taken over once that process is gone", self.lock.display());
        }
        if let Some(a) = self.heartbeat_age_s {
            write!(f, ", heartbeat {a:.0} s ago")?;
        }
        write!(f, ", {}; taken over once its heartbeat is {} s old", self.lock.display(), LOCK_STALE_AFTER.as_secs())
    }
}

/// A lock file as read: its holder and the age of its heartbeat.
struct Holder {
    text: String,
    host: String,
    pid: String,
    age: Option<Duration>,
}

impl Holder {
    fn read(path: &Path) -> Option<Self> {
        let text = fs::read_to_string(path).ok()?;
        let age = fs::metadata(path).and_then(|m| m.modified()).ok().map(|t| SystemTime::now().duration_since(t).unwrap_or_default());
        // "host pid token" (a lock from before heartbeats: "host pid").
        let mut it = text.split_whitespace();
        let (host, pid) = (it.next().unwrap_or("").to_string(), it.next().unwrap_or("").to_string());
        Some(Self { text, host, pid, age })
    }

    /// Why the lock may be taken over, if it may.
    fn stale(&self) -> Option<String> {
        // On this host the process table is the truth (a live holder
        // stopped for a while is still the holder); elsewhere, the heartbeat.
        if self.host == hostname() {
            return (!self.pid.parse::<i32>().is_ok_and(process_alive)).then(|| format!("its process (pid {}) is gone", self.pid));
        }
        self.age.filter(|a| *a > LOCK_STALE_AFTER).map(|a| format!("its heartbeat is {} s old", a.as_secs()))
    }

    fn held(&self, path: &Path) -> Held {
        Held { lock: path.to_path_buf(), host: self.host.clone(), pid: self.pid.clone(), heartbeat_age_s: self.age.map(|a| a.as_secs_f64()) }
    }
}

/// The holder of the lock at `path`, if there is one: for reports that
/// name who is working on what.
pub fn lock_holder(path: &Path) -> Option<(Held, bool)> {
    let h = Holder::read(path)?;
    Some((h.held(path), h.stale().is_some()))
}

impl ProcessLock {
    /// The lock at `path`, or `Ok(Err(held))` when a live process has it.
    /// Taking over a stale lock prints a line saying whose and why.
    pub fn take(path: &Path) -> Result<std::result::Result<Self, Held>> {
        let token = format!("{} {} {:016x}", hostname(), std::process::id(), unique());
        for _ in 0..8 {
            match fs::OpenOptions::new().write(true).create_new(true).open(path) {
                Ok(mut f) => {
                    f.write_all(token.as_bytes()).and_then(|_| f.sync_all()).with_context(|| format!("writing {}", path.display()))?;
                    return Ok(Ok(Self::hold(path, token)));
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let Some(h) = Holder::read(path) else { continue };
                    let Some(why) = h.stale() else { return Ok(Err(h.held(path))) };
                    match take_over(path, &h)? {
                        Some(true) => eprintln!("drive: {}: taking over the lock of host {} pid {}: {why}", path.display(), h.host, h.pid),
                        Some(false) => {}
                        // Another process is taking it over right now.
                        None => return Ok(Err(h.held(path))),
                    }
                }
                Err(e) => return Err(e).with_context(|| format!("creating {}", path.display())),
            }
        }
        anyhow::bail!("{}: could not take the lock", path.display())
    }

    fn hold(path: &Path, token: String) -> Self {
        let (stop, wait) = mpsc::channel::<()>();
        let (p, t) = (path.to_path_buf(), token.clone());
        let beat = std::thread::Builder::new()
            .name("lock-heartbeat".into())
            .spawn(move || {
                while let Err(mpsc::RecvTimeoutError::Timeout) = wait.recv_timeout(LOCK_HEARTBEAT) {
                    let mine = fs::read_to_string(&p).is_ok_and(|s| s == t);
                    if !mine || fs::OpenOptions::new().write(true).open(&p).and_then(|f| f.set_modified(SystemTime::now())).is_err() {
                        // Another process works here now (this one was stalled past
                        // the stale limit): going on, or saving, would write beside it.
                        eprintln!("drive: lost the lock {} (taken over or removed while this process was stalled): stopping without saving", p.display());
                        std::process::exit(1);
                    }
                }
            })
            .ok();
        Self { path: path.to_path_buf(), token, stop: Some(stop), beat }
    }

}

/// Removes the stale lock `h` at `path` under the `.takeover` file:
/// Some(true) when this process removed it, Some(false) when it had already
/// changed (taken or released), None while another process holds the takeover.
fn take_over(path: &Path, h: &Holder) -> Result<Option<bool>> {
    let mut name = path.as_os_str().to_owned();
    name.push(".takeover");
    let guard = PathBuf::from(name);
    match fs::OpenOptions::new().write(true).create_new(true).open(&guard) {
        Ok(_) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
            // A takeover takes milliseconds: one this old was left by a process that died in it.
            if fs::metadata(&guard).and_then(|m| m.modified()).is_ok_and(|t| t.elapsed().unwrap_or_default() > LOCK_STALE_AFTER) {
                let _ = fs::remove_file(&guard);
            }
            return Ok(None);
        }
        Err(e) => return Err(e).with_context(|| format!("creating {}", guard.display())),
    }
    // Under the guard: remove the lock only if it is still the stale one seen.
    let still = Holder::read(path).is_some_and(|now| now.text == h.text && now.stale().is_some());
    let removed = still && fs::remove_file(path).is_ok();
    let _ = fs::remove_file(&guard);
    Ok(Some(removed))
}

/// A token no other taking shares (time and a per-process counter).
fn unique() -> u64 {
    static N: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let t = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).unwrap_or_default().as_nanos() as u64;
    t ^ (N.fetch_add(1, Ordering::Relaxed) << 48) ^ ((std::process::id() as u64) << 20)
}

impl Drop for ProcessLock {
    fn drop(&mut self) {
        drop(self.stop.take());
        if let Some(b) = self.beat.take() {
            let _ = b.join();
        }
        // A lock taken over meanwhile is the new holder's: leave it.
        if fs::read_to_string(&self.path).is_ok_and(|s| s == self.token) {
            let _ = fs::remove_file(&self.path);
        }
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
