//! Files on disk: the one place Rigel commits files, and the one resolver of file references found
//! inside (possibly untrusted) files.
//!
//! Committing a file: its bytes go to a temporary sibling `.NAME.<pid>.<n>.tmp` (created new, so a planted
//! symlink is not followed), which is fsynced, renamed over NAME, and the folder is fsynced; a crash or kill
//! at any point leaves the old file or the new one, never a mix, and a failed write removes its temporaries.
//! Temporaries of the same target left by a killed writer (whose process is gone) are removed first.
//!
//! Committing a pair (glTF + its buffer, RigNet rig text + its OBJ): the companion is stored under a name
//! derived from its content, `STEM.HASH.EXT` (64-bit FNV-1a, hex), and renamed first; the file that names
//! it is renamed second, the single commit point. A kill before that rename leaves the old pair whole (plus
//! an unnamed companion); after it, the new pair. Companions of the same stem that the new file no longer
//! names are removed last.
//!
//! [`Commit`] is the list of these steps: running only its first `k` steps ([`Commit::run_steps`]) leaves
//! exactly the disk state of a kill after step `k`, which is how the tests check every point.
//!
//! Reading a reference ([`read_contained`]): only a relative path that stays inside the referring file's
//! folder (no absolute path, no `..`, no symlink leading out), only a regular file (never a device, FIFO,
//! socket or folder), and at most a stated number of bytes.

use std::borrow::Cow;
use std::io::{Read, Write};
use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// A file that could not be committed; nothing of the commit is left but what a kill would leave.
#[derive(Debug, thiserror::Error)]
#[error("cannot write {path}: {source}")]
pub struct WriteError {
    pub path: PathBuf,
    #[source]
    pub source: std::io::Error,
}

/// Why a referenced file was not read.
#[derive(Debug, thiserror::Error)]
pub enum ReadRefused {
    #[error("{0} is an absolute path; only paths relative to the referring file's folder are read")]
    Absolute(String),
    #[error("{0} leads out of the referring file's folder")]
    Escapes(String),
    #[error("{0} is not a regular file")]
    NotRegular(PathBuf),
    #[error("{path} has {len} bytes, more than the {max} allowed")]
    TooLarge { path: PathBuf, len: u64, max: u64 },
    #[error("cannot read {path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
}

/// What [`read_contained`] does with a file longer than its limit.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Oversize {
    /// Read the first `max_bytes` (a glTF buffer file may be longer than its `byteLength`).
    ReadPrefix,
    Refuse,
}

/// 64-bit FNV-1a of `bytes`: a hash stable across platforms and releases, for companion file names,
/// content hashes and hash-based data splits (not for hash tables of untrusted keys).
pub fn fnv1a(bytes: impl IntoIterator<Item = u8>) -> u64 {
    bytes.into_iter().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// Writes `bytes` to `path` atomically and durably (see the module doc).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    Commit::file(path, bytes).run()
}

/// The second file of a pair, stored beside the first under a content-derived name.
pub struct Companion<'a> {
    stem: String,
    ext: &'static str,
    name: String,
    bytes: Cow<'a, [u8]>,
}

/// The content-derived name `STEM.HASH.EXT` of a companion of `primary`; `None` when the stem is not UTF-8.
pub fn companion_name(primary: &Path, ext: &str, bytes: &[u8]) -> Option<String> {
    let stem = primary.file_stem()?.to_str()?;
    Some(format!("{stem}.{:016x}.{ext}", fnv1a(bytes.iter().copied())))
}

impl<'a> Companion<'a> {
    /// `None` when `primary`'s stem is not UTF-8 (the name has to go into the primary's text).
    pub fn new(primary: &Path, ext: &'static str, bytes: impl Into<Cow<'a, [u8]>>) -> Option<Self> {
        let bytes = bytes.into();
        let name = companion_name(primary, ext, &bytes)?;
        let stem = primary.file_stem()?.to_str()?.to_string();
        Some(Companion { stem, ext, name, bytes })
    }

    /// The file name (no folder) the primary must refer to.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Whether `file_name` is a companion of the same stem and extension under another content hash.
    fn is_superseded(&self, file_name: &str) -> bool {
        let hash = file_name
            .strip_prefix(self.stem.as_str())
            .and_then(|rest| rest.strip_prefix('.'))
            .and_then(|rest| rest.strip_suffix(self.ext))
            .and_then(|rest| rest.strip_suffix('.'));
        file_name != self.name
            && hash.is_some_and(|h| h.len() == 16 && h.bytes().all(|b| b.is_ascii_hexdigit()))
    }
}

enum Step<'a> {
    RemoveStaleTemps { target: PathBuf },
    Write { temp: PathBuf, target: PathBuf, bytes: Cow<'a, [u8]> },
    Rename { temp: PathBuf, target: PathBuf },
    SyncDir { dir: PathBuf, target: PathBuf },
    RemoveSuperseded { dir: PathBuf, companion: Companion<'a> },
}

/// The steps that commit one file or a pair, in order (see the module doc).
pub struct Commit<'a> {
    steps: Vec<Step<'a>>,
}

static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

fn dir_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

fn file_name_of(path: &Path) -> String {
    path.file_name().map_or_else(|| "out".to_string(), |n| n.to_string_lossy().into_owned())
}

impl<'a> Commit<'a> {
    /// Commits `bytes` as `path`.
    pub fn file(path: &Path, bytes: impl Into<Cow<'a, [u8]>>) -> Self {
        let mut commit = Commit { steps: Vec::new() };
        commit.push_file(path.to_path_buf(), bytes.into());
        commit
    }

    /// Commits `companion` beside `primary`, then `primary_bytes` (which name it) as `primary`.
    pub fn pair(
        primary: &Path,
        primary_bytes: impl Into<Cow<'a, [u8]>>,
        mut companion: Companion<'a>,
    ) -> Self {
        let mut commit = Commit { steps: Vec::new() };
        let dir = dir_of(primary);
        let bytes = std::mem::take(&mut companion.bytes);
        commit.push_file(dir.join(&companion.name), bytes);
        commit.push_file(primary.to_path_buf(), primary_bytes.into());
        commit.steps.push(Step::RemoveSuperseded { dir, companion });
        commit
    }

    fn push_file(&mut self, target: PathBuf, bytes: Cow<'a, [u8]>) {
        let temp = dir_of(&target).join(format!(
            ".{}.{}.{}.tmp",
            file_name_of(&target),
            std::process::id(),
            TEMP_COUNTER.fetch_add(1, Ordering::Relaxed)
        ));
        let dir = dir_of(&target);
        self.steps.push(Step::RemoveStaleTemps { target: target.clone() });
        self.steps.push(Step::Write { temp: temp.clone(), target: target.clone(), bytes });
        self.steps.push(Step::Rename { temp, target: target.clone() });
        self.steps.push(Step::SyncDir { dir, target });
    }

    /// How many steps the commit has.
    pub fn steps(&self) -> usize {
        self.steps.len()
    }

    /// One line per step, for tests and diagnostics.
    pub fn describe(&self) -> Vec<String> {
        self.steps
            .iter()
            .map(|step| match step {
                Step::RemoveStaleTemps { target } => {
                    format!("remove stale temporaries of {}", target.display())
                }
                Step::Write { temp, .. } => format!("write and fsync {}", temp.display()),
                Step::Rename { temp, target } => format!("rename {} to {}", temp.display(), target.display()),
                Step::SyncDir { dir, .. } => format!("fsync folder {}", dir.display()),
                Step::RemoveSuperseded { dir, companion } => {
                    format!("remove superseded {}.*.{} in {}", companion.stem, companion.ext, dir.display())
                }
            })
            .collect()
    }

    /// Runs every step.
    pub fn run(self) -> Result<(), WriteError> {
        self.run_steps(self.steps.len())
    }

    /// Runs the first `count` steps: the disk state a kill after step `count` leaves. On an error, this
    /// commit's temporaries are removed.
    pub fn run_steps(&self, count: usize) -> Result<(), WriteError> {
        for step in &self.steps[..count.min(self.steps.len())] {
            if let Err(e) = self.run_step(step) {
                for step in &self.steps {
                    if let Step::Write { temp, .. } = step {
                        let _ = std::fs::remove_file(temp);
                    }
                }
                return Err(e);
            }
        }
        Ok(())
    }

    fn run_step(&self, step: &Step) -> Result<(), WriteError> {
        let fail = |path: &Path| {
            let path = path.to_path_buf();
            move |source| WriteError { path, source }
        };
        match step {
            Step::RemoveStaleTemps { target } => remove_stale_temps(target).map_err(fail(target)),
            Step::Write { temp, target, bytes } => (|| {
                let mut file = std::fs::OpenOptions::new().write(true).create_new(true).open(temp)?;
                file.write_all(bytes)?;
                file.sync_all()
            })()
            .map_err(fail(target)),
            Step::Rename { temp, target } => std::fs::rename(temp, target).map_err(fail(target)),
            Step::SyncDir { dir, target } => {
                std::fs::File::open(dir).and_then(|d| d.sync_all()).map_err(fail(target))
            }
            Step::RemoveSuperseded { dir, companion } => {
                for entry in std::fs::read_dir(dir).map_err(fail(dir))? {
                    let entry = entry.map_err(fail(dir))?;
                    if entry.file_name().to_str().is_some_and(|n| companion.is_superseded(n)) {
                        std::fs::remove_file(entry.path()).map_err(fail(&entry.path()))?;
                    }
                }
                Ok(())
            }
        }
    }
}

/// Removes `.NAME.<pid>.<n>.tmp` beside `target` whose writer process is gone. Liveness is read from
/// `/proc`; without it (not Linux) nothing is removed.
fn remove_stale_temps(target: &Path) -> std::io::Result<()> {
    let proc = Path::new("/proc");
    if !proc.join("self").exists() {
        return Ok(());
    }
    let dir = dir_of(target);
    let prefix = format!(".{}.", file_name_of(target));
    for entry in std::fs::read_dir(&dir)? {
        let entry = entry?;
        let name = entry.file_name();
        let Some(pid) = name
            .to_str()
            .and_then(|n| n.strip_prefix(&prefix))
            .and_then(|rest| rest.strip_suffix(".tmp"))
            .and_then(|rest| rest.split_once('.'))
            .filter(|(pid, n)| {
                n.bytes().all(|b| b.is_ascii_digit()) && pid.bytes().all(|b| b.is_ascii_digit())
            })
            .and_then(|(pid, _)| pid.parse::<u32>().ok())
        else {
            continue;
        };
        if !proc.join(pid.to_string()).exists() {
            match std::fs::remove_file(entry.path()) {
                Err(e) if e.kind() != std::io::ErrorKind::NotFound => return Err(e),
                _ => {}
            }
        }
    }
    Ok(())
}

/// The bytes of the file `relative` (already percent-decoded) names inside `base`, under the rules of the
/// module doc: at most `max_bytes` of them, a longer file read in part or refused as `oversize` says.
///
/// The check is made on the canonical path, which is then opened and checked again as a regular file; a
/// concurrent attacker swapping folders for symlinks in between is outside what this guards against.
pub fn read_contained(
    base: &Path,
    relative: &str,
    max_bytes: u64,
    oversize: Oversize,
) -> Result<Vec<u8>, ReadRefused> {
    let rel = Path::new(relative);
    if rel.has_root() || rel.components().any(|c| matches!(c, Component::Prefix(_) | Component::RootDir)) {
        return Err(ReadRefused::Absolute(relative.to_string()));
    }
    if rel.components().any(|c| c == Component::ParentDir) {
        return Err(ReadRefused::Escapes(relative.to_string()));
    }
    let io = |path: &Path| {
        let path = path.to_path_buf();
        move |source| ReadRefused::Io { path, source }
    };
    let base = base.canonicalize().map_err(io(base))?;
    let joined = base.join(rel);
    let path = joined.canonicalize().map_err(io(&joined))?;
    if !path.starts_with(&base) || path == base {
        return Err(ReadRefused::Escapes(relative.to_string()));
    }
    // Checked before opening: opening a FIFO for reading would block.
    if !std::fs::metadata(&path).map_err(io(&path))?.is_file() {
        return Err(ReadRefused::NotRegular(path));
    }
    let file = std::fs::File::open(&path).map_err(io(&path))?;
    let meta = file.metadata().map_err(io(&path))?;
    if !meta.is_file() {
        return Err(ReadRefused::NotRegular(path));
    }
    if meta.len() > max_bytes && oversize == Oversize::Refuse {
        return Err(ReadRefused::TooLarge { path, len: meta.len(), max: max_bytes });
    }
    let mut bytes = Vec::with_capacity(meta.len().min(max_bytes) as usize);
    file.take(max_bytes).read_to_end(&mut bytes).map_err(io(&path))?;
    Ok(bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fnv1a_matches_the_published_test_vectors() {
        assert_eq!(fnv1a(*b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a(*b"a"), 0xaf63_dc4c_8601_ec8c);
        assert_eq!(fnv1a(*b"foobar"), 0x8594_4171_f739_67e8);
    }

    fn names(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> =
            std::fs::read_dir(dir).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
        names.sort();
        names
    }

    /// The pid of a process that has exited (and been reaped), so no process has it for now.
    fn dead_pid() -> u32 {
        let mut child = std::process::Command::new("true").spawn().unwrap();
        let pid = child.id();
        child.wait().unwrap();
        pid
    }

    #[test]
    fn every_rename_follows_an_fsynced_write_and_precedes_a_folder_fsync() {
        let dir = tempfile::tempdir().unwrap();
        let primary = dir.path().join("a.gltf");
        let companion = Companion::new(&primary, "bin", &b"buffer"[..]).unwrap();
        let plan = Commit::pair(&primary, &b"json"[..], companion).describe();
        let kinds: Vec<&str> = plan.iter().map(|line| line.split(' ').next().unwrap()).collect();
        assert_eq!(
            kinds,
            ["remove", "write", "rename", "fsync", "remove", "write", "rename", "fsync", "remove"],
            "{plan:#?}"
        );
        assert!(plan[2].ends_with(&format!("a.{:016x}.bin", fnv1a(*b"buffer"))), "{}", plan[2]);
        assert!(plan[6].ends_with("a.gltf"), "the primary's rename is the commit point: {}", plan[6]);
    }

    #[test]
    fn stale_temporaries_of_dead_writers_of_the_same_target_are_removed_before_writing() {
        let dir = tempfile::tempdir().unwrap();
        let (dead, alive) = (dead_pid(), std::process::id());
        let keep = [
            format!(".out.glb.{alive}.0.tmp"),
            format!(".other.glb.{dead}.0.tmp"),
            format!(".out.glb.{dead}.x.tmp"),
        ];
        for name in keep.iter().chain([&format!(".out.glb.{dead}.3.tmp")]) {
            std::fs::write(dir.path().join(name), b"partial").unwrap();
        }
        write_atomic(&dir.path().join("out.glb"), b"new").unwrap();
        let mut expected: Vec<String> = keep.to_vec();
        expected.push("out.glb".into());
        expected.sort();
        assert_eq!(names(dir.path()), expected);
    }

    #[test]
    fn a_failed_write_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("sub");
        std::fs::create_dir(&target).unwrap();
        std::fs::write(target.join("inside"), b"x").unwrap();
        // Renaming a file over a non-empty folder fails after the temporary was written.
        let err = write_atomic(&target, b"new").unwrap_err();
        assert!(err.to_string().contains("sub"), "{err}");
        assert_eq!(names(dir.path()), ["sub"]);
    }

    #[test]
    fn contained_reads_refuse_what_lies_outside_or_is_not_a_regular_file() {
        let outer = tempfile::tempdir().unwrap();
        let base = outer.path().join("asset");
        std::fs::create_dir_all(base.join("sub")).unwrap();
        std::fs::write(outer.path().join("secret"), b"secret").unwrap();
        std::fs::write(base.join("sub/data.bin"), b"0123456789").unwrap();
        std::os::unix::fs::symlink(outer.path().join("secret"), base.join("link")).unwrap();
        std::os::unix::fs::symlink("sub/data.bin", base.join("inner_link")).unwrap();
        std::os::unix::fs::symlink("/dev/zero", base.join("zero")).unwrap();
        let _socket = std::os::unix::net::UnixListener::bind(base.join("socket")).unwrap();
        let read = |rel: &str| read_contained(&base, rel, 4, Oversize::ReadPrefix);
        assert_eq!(read("sub/data.bin").unwrap(), b"0123", "at most max_bytes");
        assert_eq!(read("./inner_link").unwrap(), b"0123", "a symlink inside the folder is followed");
        assert!(matches!(
            read_contained(&base, "sub/data.bin", 4, Oversize::Refuse),
            Err(ReadRefused::TooLarge { len: 10, max: 4, .. })
        ));
        for absolute in ["/etc/hostname", "/dev/zero"] {
            assert!(matches!(read(absolute), Err(ReadRefused::Absolute(_))), "{absolute}");
        }
        for escape in ["../secret", "sub/../../secret", "link", "zero"] {
            assert!(matches!(read(escape), Err(ReadRefused::Escapes(_))), "{escape}");
        }
        for special in ["sub", "socket"] {
            assert!(matches!(read(special), Err(ReadRefused::NotRegular(_))), "{special}");
        }
        assert!(matches!(read("."), Err(ReadRefused::Escapes(_))), "the folder itself");
        let missing = read("absent.bin").unwrap_err().to_string();
        assert!(missing.contains("absent.bin"), "{missing}");
    }
}
