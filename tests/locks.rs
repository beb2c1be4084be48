//! Locks that cannot outlive their process on any host: a heartbeat keeps a
//! lock alive, a lock from another host whose heartbeat is older than the
//! stale limit is taken over, and of many processes racing for one stale
//! lock exactly one wins.

use std::fs;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, SystemTime};

use drive::fsutil::{LOCK_HEARTBEAT, LOCK_STALE_AFTER, ProcessLock};

/// A lock as another host's drive writes it, its heartbeat `age` old.
fn foreign_lock(path: &Path, age: Duration) {
    fs::write(path, "node-elsewhere 4242 00000000deadbeef").unwrap();
    let f = fs::OpenOptions::new().write(true).open(path).unwrap();
    f.set_modified(SystemTime::now() - age).unwrap();
}

#[test]
fn another_hosts_lock_is_taken_over_only_when_its_heartbeat_is_old() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(".lock");
    foreign_lock(&path, Duration::from_secs(2));
    let held = ProcessLock::take(&path).unwrap().err().expect("a fresh heartbeat on another host holds the lock");
    assert_eq!((held.host.as_str(), held.pid.as_str()), ("node-elsewhere", "4242"));
    assert!(held.to_string().contains("node-elsewhere"), "{held}");
    foreign_lock(&path, LOCK_STALE_AFTER + Duration::from_secs(5));
    let lock = ProcessLock::take(&path).unwrap().expect("a stale heartbeat is taken over");
    let text = fs::read_to_string(&path).unwrap();
    assert!(text.contains(&std::process::id().to_string()) && !text.contains("node-elsewhere"), "{text}");
    drop(lock);
    assert!(!path.exists(), "the lock outlived its holder");
}

#[test]
fn a_held_lock_keeps_its_heartbeat_fresh() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(".lock");
    let _lock = ProcessLock::take(&path).unwrap().unwrap();
    let old = SystemTime::now() - Duration::from_secs(3600);
    fs::OpenOptions::new().write(true).open(&path).unwrap().set_modified(old).unwrap();
    std::thread::sleep(LOCK_HEARTBEAT + Duration::from_secs(2));
    let age = fs::metadata(&path).unwrap().modified().unwrap().elapsed().unwrap();
    assert!(age < LOCK_HEARTBEAT + Duration::from_secs(1), "heartbeat {age:?} old");
}

/// Run as a child (see below): takes the lock named by RACE_LOCK, says
/// whether it won, and holds a winning lock a while so that late racers
/// meet it.
#[test]
fn race_child() {
    let Ok(path) = std::env::var("RACE_LOCK") else { return };
    // All racers start at one instant, so that they find the stale lock together.
    let at: u128 = std::env::var("RACE_AT").unwrap().parse().unwrap();
    let now = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).unwrap().as_millis();
    std::thread::sleep(Duration::from_millis(at.saturating_sub(now) as u64));
    match ProcessLock::take(Path::new(&path)).unwrap() {
        Ok(_lock) => {
            println!("RACE won");
            std::thread::sleep(Duration::from_secs(3));
        }
        Err(held) => println!("RACE held by {} {}", held.host, held.pid),
    }
}

#[test]
fn of_many_processes_racing_for_a_stale_lock_exactly_one_wins() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(".lock");
    for round in 0..3 {
        foreign_lock(&path, LOCK_STALE_AFTER + Duration::from_secs(30));
        let at = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).unwrap().as_millis() + 1500;
        let children: Vec<_> = (0..16)
            .map(|_| {
                Command::new(std::env::current_exe().unwrap())
                    .args(["--exact", "race_child", "--nocapture", "--test-threads", "1"])
                    .env("RACE_LOCK", &path)
                    .env("RACE_AT", at.to_string())
                    .stdout(Stdio::piped())
                    .stderr(Stdio::piped())
                    .spawn()
                    .unwrap()
            })
            .collect();
        let outs: Vec<String> = children.into_iter().map(|c| String::from_utf8_lossy(&c.wait_with_output().unwrap().stdout).to_string()).collect();
        let won = outs.iter().filter(|o| o.contains("RACE won")).count();
        let held = outs.iter().filter(|o| o.contains("RACE held")).count();
        assert_eq!((won, held), (1, 15), "round {round}: {outs:?}");
        assert!(!path.exists(), "round {round}: the winner's lock outlived it");
    }
}
