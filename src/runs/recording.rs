//! What a recording is on disk: one MCAP file, or a rosbag2 bag folder
//! (`metadata.yaml` beside `NAME_0.mcap`, `NAME_1.mcap`, ... when rosbag2
//! splits by size or duration), which is one recording whose files follow
//! one another in time.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};

use super::mcap_read::{ChunkReader, MsgLoc, Scan};

pub const BAG_METADATA: &str = "metadata.yaml";

/// Where a message of a recording is: which of its files, and where in it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FileLoc {
    pub file: u16,
    pub loc: MsgLoc,
}

/// Positioned reads from every file of a recording.
pub struct RecordingReader {
    readers: Vec<ChunkReader>,
}

impl RecordingReader {
    /// One reader per scanned file, keeping `capacity` chunks of each decompressed.
    pub fn open(scans: &[Scan], capacity: usize) -> Result<Self> {
        Ok(Self { readers: scans.iter().map(|s| ChunkReader::open(s, capacity)).collect::<Result<_>>()? })
    }

    pub fn fetch(&mut self, at: FileLoc) -> Result<Vec<u8>> {
        let r = self.readers.get_mut(at.file as usize).with_context(|| format!("no file {} in this recording", at.file))?;
        r.fetch(at.loc)
    }
}

/// Whether `dir` is a rosbag2 bag folder: with its `metadata.yaml`, or
/// without one as a killed recorder leaves it ([`crashed_bag`]).
pub fn is_bag(dir: &Path) -> bool {
    dir.is_dir() && (dir.join(BAG_METADATA).is_file() || crashed_bag(dir).is_some_and(|c| c.chained))
}

/// A folder without `metadata.yaml` whose `.mcap` files are all
/// `STEM_0.mcap`, `STEM_1.mcap`, ... of one stem, numbered from 0 without a
/// gap: the split files of a bag whose recorder was killed before it wrote
/// the metadata (it writes it on close). `chained`: each file's first
/// message comes at or after the previous file's last, so they are one
/// timeline; else `why` says where they overlap.
pub struct CrashedBag {
    pub files: Vec<PathBuf>,
    pub chained: bool,
    pub why: String,
}

pub fn crashed_bag(dir: &Path) -> Option<CrashedBag> {
    if !dir.is_dir() || dir.join(BAG_METADATA).exists() {
        return None;
    }
    let mut named: Vec<(u64, String, PathBuf)> = Vec::new();
    for e in std::fs::read_dir(dir).ok()? {
        let p = e.ok()?.path();
        let name = p.file_name()?.to_string_lossy().to_string();
        if name.starts_with('.') || p.extension().is_none_or(|x| x != "mcap") || !p.is_file() {
            continue;
        }
        let stem = p.file_stem()?.to_string_lossy().to_string();
        let (base, n) = stem.rsplit_once('_')?;
        named.push((n.parse().ok()?, base.to_string(), p));
    }
    named.sort();
    let contiguous = named.iter().enumerate().all(|(i, (n, base, _))| *n == i as u64 && *base == named[0].1);
    if named.len() < 2 || !contiguous {
        return None;
    }
    let files: Vec<PathBuf> = named.into_iter().map(|(_, _, p)| p).collect();
    let ranges: Vec<Option<(u64, u64)>> = files.iter().map(|f| time_range(f)).collect();
    let mut why = String::new();
    for (k, w) in ranges.windows(2).enumerate() {
        if let [Some((_, end)), Some((start, _))] = w
            && start < end
        {
            let name = |i: usize| files[i].file_name().map(|n| n.to_string_lossy().to_string()).unwrap_or_default();
            why = format!("{} starts at {:.3} s, before {} ends at {:.3} s", name(k + 1), *start as f64 / 1e9, name(k), *end as f64 / 1e9);
            break;
        }
    }
    Some(CrashedBag { chained: why.is_empty(), files, why })
}

/// The first and last log time of a file's messages (None: no message could be read).
fn time_range(file: &Path) -> Option<(u64, u64)> {
    let mut r: Option<(u64, u64)> = None;
    super::mcap_read::scan(file, |m| {
        r = Some(r.map_or((m.log_time, m.log_time), |(a, b)| (a.min(m.log_time), b.max(m.log_time))));
    })
    .ok()?;
    r
}

/// The recordings at `path`: the file itself, a bag folder, or every
/// `.mcap` file and bag folder below a folder (sorted, hidden names
/// skipped; a bag folder is not searched further), so the order is stable.
pub fn find(path: &Path) -> Result<Vec<PathBuf>> {
    if path.is_file() || is_bag(path) {
        return Ok(vec![path.to_path_buf()]);
    }
    if let Some(c) = crashed_bag(path) {
        eprintln!(
            "drive: note: {} looks like a bag folder without {BAG_METADATA}, but its files overlap in time ({}): read as {} separate recordings",
            path.display(),
            c.why,
            c.files.len()
        );
        return Ok(c.files);
    }
    if !path.is_dir() {
        bail!("{}: no such file or folder", path.display());
    }
    let mut out = Vec::new();
    let mut stack = vec![path.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for e in std::fs::read_dir(&dir).with_context(|| format!("listing {}", dir.display()))? {
            let p = e.with_context(|| format!("listing {}", dir.display()))?.path();
            if p.file_name().is_some_and(|n| n.to_string_lossy().starts_with('.')) {
                continue;
            }
            if is_bag(&p) {
                out.push(p);
            } else if let Some(c) = crashed_bag(&p) {
                // Split files that overlap in time are not one recording.
                eprintln!(
                    "drive: note: {} looks like a bag folder without {BAG_METADATA}, but its files overlap in time ({}): read as {} separate recordings",
                    p.display(),
                    c.why,
                    c.files.len()
                );
                out.extend(c.files);
            } else if p.is_dir() {
                stack.push(p);
            } else if p.extension().is_some_and(|x| x == "mcap") {
                out.push(p);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// The MCAP files of a recording, in time order, and warnings about files
/// that are named but missing. A bag folder's order is its metadata's
/// `relative_file_paths`; if the metadata cannot be read, the folder's
/// `.mcap` files by their numeric suffix (`NAME_7.mcap` before `NAME_10.mcap`).
pub fn files(path: &Path) -> Result<(Vec<PathBuf>, Vec<String>)> {
    if !is_bag(path) {
        return Ok((vec![path.to_path_buf()], Vec::new()));
    }
    let meta = path.join(BAG_METADATA);
    if !meta.exists()
        && let Some(c) = crashed_bag(path)
    {
        let names: Vec<String> = c.files.iter().filter_map(|f| f.file_name()).map(|n| n.to_string_lossy().to_string()).collect();
        let w = format!(
            "{}: no {BAG_METADATA} (a recorder that was killed leaves its bag so): its files read as one timeline in the order of their numeric suffix, {}",
            path.display(),
            names.join(", ")
        );
        return Ok((c.files, vec![w]));
    }
    let mut warnings = Vec::new();
    let named = match std::fs::read_to_string(&meta) {
        Ok(text) => relative_file_paths(&text),
        Err(e) => {
            warnings.push(format!("{}: unreadable ({e}); taking the folder's .mcap files by their numeric suffix", meta.display()));
            Vec::new()
        }
    };
    let mut files = Vec::new();
    if named.is_empty() {
        if warnings.is_empty() {
            warnings.push(format!("{}: names no relative_file_paths; taking the folder's .mcap files by their numeric suffix", meta.display()));
        }
        let mut found: Vec<PathBuf> = std::fs::read_dir(path)
            .with_context(|| format!("listing {}", path.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect();
        found.sort_by_key(|p| (numeric_suffix(p), p.clone()));
        files = found;
    } else {
        for rel in named {
            let p = path.join(&rel);
            if p.is_file() {
                files.push(p);
            } else {
                warnings.push(format!("{}: split file {rel} named in {BAG_METADATA} is missing; the others are read", path.display()));
            }
        }
    }
    if files.is_empty() {
        bail!("{}: a bag folder without any readable .mcap file", path.display());
    }
    Ok((files, warnings))
}

/// `NAME_12.mcap` -> 12 (files without one sort after those with one).
fn numeric_suffix(p: &Path) -> u64 {
    let stem = p.file_stem().map(|s| s.to_string_lossy().to_string()).unwrap_or_default();
    let digits: String = stem.chars().rev().take_while(|c| c.is_ascii_digit()).collect::<Vec<_>>().into_iter().rev().collect();
    digits.parse().unwrap_or(u64::MAX)
}

/// The entries of `relative_file_paths:` in a rosbag2 `metadata.yaml`: the
/// block list under that key (`  - wbag_0.mcap`), or an inline one
/// (`relative_file_paths: [a.mcap, b.mcap]`). Only this key is read.
fn relative_file_paths(yaml: &str) -> Vec<String> {
    let unquote = |s: &str| s.trim().trim_matches('"').trim_matches('\'').to_string();
    let mut lines = yaml.lines();
    while let Some(line) = lines.next() {
        let t = line.trim_start();
        let Some(rest) = t.strip_prefix("relative_file_paths:") else { continue };
        let indent = line.len() - t.len();
        let rest = rest.trim();
        if let Some(inline) = rest.strip_prefix('[') {
            return inline.trim_end_matches(']').split(',').map(unquote).filter(|s| !s.is_empty()).collect();
        }
        let mut out = Vec::new();
        for l in lines.by_ref() {
            let lt = l.trim_start();
            if lt.is_empty() {
                continue;
            }
            let li = l.len() - lt.len();
            match lt.strip_prefix("- ") {
                Some(item) if li >= indent => out.push(unquote(item)),
                _ => break,
            }
        }
        return out;
    }
    Vec::new()
}

/// A rosbag2 `metadata.yaml` (version 5) for a bag of `files` (relative
/// names), so `ros2 bag info` and drive read the folder as one recording.
pub fn metadata_yaml(files: &[String], start_ns: u64, duration_ns: u64, topics: &[(String, String, usize)], messages: usize) -> String {
    let mut y = String::from("rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n");
    y += &format!("  duration:\n    nanoseconds: {duration_ns}\n  starting_time:\n    nanoseconds_since_epoch: {start_ns}\n");
    y += &format!("  message_count: {messages}\n  topics_with_message_count:\n");
    for (name, ty, count) in topics {
        y += &format!(
            "    - topic_metadata:\n        name: {name}\n        type: {ty}\n        serialization_format: cdr\n        offered_qos_profiles: \"\"\n      message_count: {count}\n"
        );
    }
    y += "  compression_format: \"\"\n  compression_mode: \"\"\n  relative_file_paths:\n";
    for f in files {
        y += &format!("    - {f}\n");
    }
    y
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metadata_lists_are_read_in_both_forms() {
        let block = "rosbag2_bagfile_information:\n  relative_file_paths:\n  - wbag_0.mcap\n  - \"wbag_1.mcap\"\n  starting_time: 3\n";
        assert_eq!(relative_file_paths(block), vec!["wbag_0.mcap", "wbag_1.mcap"]);
        assert_eq!(relative_file_paths("relative_file_paths: [a.mcap, 'b.mcap']\n"), vec!["a.mcap", "b.mcap"]);
        assert!(relative_file_paths("nothing: here\n").is_empty());
        let ours = metadata_yaml(&["r_0.mcap".into(), "r_1.mcap".into()], 1, 2, &[("/a".into(), "std_msgs/msg/Float32".into(), 3)], 3);
        assert_eq!(relative_file_paths(&ours), vec!["r_0.mcap", "r_1.mcap"]);
        assert_eq!(numeric_suffix(Path::new("x/run_10.mcap")), 10);
        assert!(numeric_suffix(Path::new("x/run_7.mcap")) < numeric_suffix(Path::new("x/run_10.mcap")));
    }

    /// The real split bag's files copied into folders without metadata.yaml,
    /// as a killed recorder leaves them: in order they read as one
    /// recording; with one file's messages moved into another's time range
    /// (here: the files renumbered out of time order) they are separate.
    #[test]
    fn a_split_bag_without_metadata_reads_as_one_timeline_unless_its_files_overlap() {
        let bag = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/real/rosbag2_wbag_split");
        if !bag.is_dir() {
            eprintln!("SKIPPED: {} not found", bag.display());
            return;
        }
        let root = tempfile::tempdir().unwrap();
        let crashed = root.path().join("crashed");
        std::fs::create_dir(&crashed).unwrap();
        for k in 0..5 {
            std::fs::copy(bag.join(format!("wbag_{k}.mcap")), crashed.join(format!("wbag_{k}.mcap"))).unwrap();
        }
        assert!(is_bag(&crashed));
        assert_eq!(find(root.path()).unwrap(), vec![crashed.clone()]);
        let (files, warnings) = files(&crashed).unwrap();
        let names: Vec<_> = files.iter().map(|f| f.file_name().unwrap().to_string_lossy().to_string()).collect();
        assert_eq!(names, ["wbag_0.mcap", "wbag_1.mcap", "wbag_2.mcap", "wbag_3.mcap", "wbag_4.mcap"]);
        assert!(warnings.len() == 1 && warnings[0].contains("no metadata.yaml") && warnings[0].contains("wbag_0.mcap, wbag_1.mcap"), "{warnings:?}");
        // Numbered against time: 0 is the recording's second part, 1 its first.
        let mixed = root.path().join("mixed");
        std::fs::create_dir(&mixed).unwrap();
        std::fs::copy(bag.join("wbag_1.mcap"), mixed.join("run_0.mcap")).unwrap();
        std::fs::copy(bag.join("wbag_0.mcap"), mixed.join("run_1.mcap")).unwrap();
        let c = crashed_bag(&mixed).unwrap();
        assert!(!c.chained && c.why.contains("run_1.mcap starts at"), "{}", c.why);
        assert!(!is_bag(&mixed));
        assert_eq!(find(&mixed).unwrap().len(), 2);
        // Two unrelated files are not a bag at all.
        let loose = root.path().join("loose");
        std::fs::create_dir(&loose).unwrap();
        std::fs::copy(bag.join("wbag_0.mcap"), loose.join("a.mcap")).unwrap();
        std::fs::copy(bag.join("wbag_1.mcap"), loose.join("b.mcap")).unwrap();
        assert!(crashed_bag(&loose).is_none());
    }

    #[test]
    fn the_real_split_bag_reads_in_metadata_order() {
        let bag = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data/real/rosbag2_wbag_split");
        if !bag.is_dir() {
            eprintln!("SKIPPED: {} not found", bag.display());
            return;
        }
        let (files, warnings) = files(&bag).unwrap();
        let names: Vec<_> = files.iter().map(|f| f.file_name().unwrap().to_string_lossy().to_string()).collect();
        assert_eq!(names, ["wbag_0.mcap", "wbag_1.mcap", "wbag_2.mcap", "wbag_3.mcap", "wbag_4.mcap"]);
        assert!(warnings.is_empty(), "{warnings:?}");
        assert_eq!(find(bag.parent().unwrap()).unwrap().iter().filter(|p| p.ends_with("rosbag2_wbag_split")).count(), 1);
    }
}
