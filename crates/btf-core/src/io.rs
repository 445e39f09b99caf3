//! Crash-safe output: every file the pipeline writes goes to a temporary in the same folder
//! and is renamed over the target only once it is complete and flushed, so a run killed at
//! any point leaves either the old good file or none, never half of one.
//!
//! A temporary is made to be safe in a folder that other users, other processes and other
//! machines share (the band-per-job workflow on a cluster file system):
//!
//! - its name is unpredictable (`.NAME.partial-HOST-PID-RANDOM`) and it is created with
//!   `O_EXCL` and mode 0600 ([`tempfile`]), so a link planted at a guessed name is never
//!   followed and nobody else can read it before it is renamed; renamed, it takes the mode
//!   any Unix tool's output takes, 0666 less the process's umask ([`output_mode`]: 0644
//!   under 022), so a web server's user or a colleague can read it;
//! - its writer holds an advisory lock (`flock`) on it for its whole life. A sweep of left
//!   temporaries ([`remove_dead_temporaries`]) removes only files it can lock, which no live
//!   writer on any host holds, that belong to the current user and are regular files. The
//!   host and PID in the name only say who wrote it; they decide nothing (another host's
//!   `/proc` is not this one's);
//! - every live temporary is listed in one registry, so a process stopped by SIGINT or
//!   SIGTERM can remove them all before it exits ([`abandon_live_temporaries`], which the
//!   `btf` binary calls from its signal handler).

use rustix::fs::FlockOperation;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::sync::Mutex;
use tempfile::TempPath;

/// `mode` less the process's umask: the mode an output file takes (0o666 for data, 0o777 for
/// a script), as `open(2)` would give it. The umask is read once from `/proc/self/status`
/// (setting it to read it back would race with other threads creating files); where it
/// cannot be read, 022 is assumed.
pub fn output_mode(mode: u32) -> u32 {
    static UMASK: std::sync::OnceLock<u32> = std::sync::OnceLock::new();
    let umask = *UMASK.get_or_init(|| {
        std::fs::read_to_string("/proc/self/status")
            .ok()
            .and_then(|s| {
                let line = s.lines().find(|l| l.starts_with("Umask:"))?;
                u32::from_str_radix(line["Umask:".len()..].trim(), 8).ok()
            })
            .unwrap_or(0o022)
    });
    mode & !umask
}

/// The temporaries this process has open, by path (removed on a signal).
static LIVE: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

fn live() -> std::sync::MutexGuard<'static, Vec<PathBuf>> {
    // A panic while the list was held leaves it as valid as before: keep using it.
    LIVE.lock().unwrap_or_else(|e| e.into_inner())
}

/// This machine's name as it goes into temporary names: letters, digits and `-` only, at
/// most 32 of them.
fn host_tag() -> String {
    let uname = rustix::system::uname();
    let tag: String = uname
        .nodename()
        .to_string_lossy()
        .chars()
        .map(|c| if c.is_ascii_alphanumeric() { c } else { '-' })
        .take(32)
        .collect();
    if tag.is_empty() { "host".into() } else { tag }
}

/// The prefix of every temporary of the output `path`: `.NAME.partial-`.
fn partial_prefix(path: &Path) -> String {
    format!(
        ".{}.partial-",
        path.file_name()
            .map(|n| n.to_string_lossy())
            .unwrap_or_default()
    )
}

/// The folder `path` lies in (`.` for a bare name).
fn folder_of(path: &Path) -> &Path {
    match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    }
}

/// A temporary file, locked by this process while it lives and removed when dropped unless
/// it was [`Temporary::persist`]ed under its final name.
#[derive(Debug)]
pub struct Temporary {
    /// Removes the file when dropped; `None` once persisted.
    path: Option<TempPath>,
    /// A handle that holds the `flock` for as long as the temporary lives (a duplicate of
    /// the writer's handle shares its lock).
    _lock: File,
}

impl Temporary {
    /// A temporary for the output `target`, in `target`'s folder, and the handle to write it
    /// through (read and write, positioned at the start).
    pub fn for_target(target: &Path) -> std::io::Result<(Self, File)> {
        Self::in_dir(folder_of(target), &partial_prefix(target))
    }

    /// A temporary in `dir` whose name starts with `prefix`, followed by this host's name,
    /// this process's id and random letters; and the handle to write it through.
    pub fn in_dir(dir: &Path, prefix: &str) -> std::io::Result<(Self, File)> {
        let prefix = format!("{prefix}{}-{}-", host_tag(), std::process::id());
        // A sweep may lock and remove the file between its creation and our lock: then the
        // file we lock has no name any more, and we make another.
        for _ in 0..8 {
            let named = tempfile::Builder::new()
                .prefix(&prefix)
                .rand_bytes(10)
                .tempfile_in(dir)?;
            // A file system without locks (some FUSE ones) refuses flock: the temporary is
            // then written unlocked, and no sweep there can lock it either, so none removes
            // it (safe, and a rerun's own temporary is a new name).
            let _ = rustix::fs::flock(named.as_file(), FlockOperation::LockExclusive);
            if named.as_file().metadata()?.nlink() == 0 {
                continue;
            }
            let (file, path) = named.into_parts();
            let lock = file.try_clone()?;
            live().push(path.to_path_buf());
            return Ok((
                Self {
                    path: Some(path),
                    _lock: lock,
                },
                file,
            ));
        }
        Err(std::io::Error::other(format!(
            "cannot keep a temporary file in '{}': each one was removed as soon as it was made",
            dir.display()
        )))
    }

    /// Where the temporary is now.
    pub fn path(&self) -> &Path {
        self.path
            .as_deref()
            .expect("a temporary has a path until persisted")
    }

    /// Renames the temporary to `target` (in the same folder, so the rename is atomic), with
    /// the output's mode ([`output_mode`]). The caller has flushed and synced its handle.
    pub fn persist(mut self, target: &Path) -> std::io::Result<()> {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(
            self.path(),
            std::fs::Permissions::from_mode(output_mode(0o666)),
        )?;
        let path = self.path.take().expect("persisted once");
        // Under the registry's lock, so that a signal handler that has begun removing the
        // live temporaries never sees one renamed under it.
        let mut live = live();
        let at = path.to_path_buf();
        match path.persist(target) {
            Ok(()) => {
                live.retain(|p| *p != at);
                Ok(())
            }
            Err(e) => {
                self.path = Some(e.path);
                Err(e.error)
            }
        }
    }
}

impl Drop for Temporary {
    fn drop(&mut self) {
        if let Some(path) = &self.path {
            live().retain(|p| p != &path.to_path_buf());
        }
        // `path` (a TempPath) removes the file as it drops.
    }
}

/// Removes every live temporary of this process and returns each one's path and size; the
/// registry stays locked afterwards, so no temporary is renamed into place after this.
/// For a signal handler, just before the process exits.
pub fn abandon_live_temporaries() -> Vec<(PathBuf, u64)> {
    let guard = live();
    let removed = guard
        .iter()
        .filter_map(|p| {
            let len = std::fs::symlink_metadata(p).map_or(0, |m| m.len());
            std::fs::remove_file(p).ok().map(|()| (p.clone(), len))
        })
        .collect();
    // Hold the lock until exit: a writer that finishes now must not rename its file.
    std::mem::forget(guard);
    removed
}

/// [`try_lock`], waiting for the holder to let go.
pub fn lock(path: &Path) -> std::io::Result<File> {
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(path)?;
    // A file system without locks: nothing to hold (as in `try_lock`).
    let _ = rustix::fs::flock(&file, FlockOperation::LockExclusive);
    Ok(file)
}

/// Takes the exclusive `flock` on the lock file `path` (created if missing) without waiting:
/// the open handle holds it until dropped (or the process ends, however it ends); `None`
/// when another process, on this host or another sharing the file system, holds it. Unlike
/// a PID in a file, this needs no `/proc` of the holder's host and never goes stale.
pub fn try_lock(path: &Path) -> std::io::Result<Option<File>> {
    try_flock(path, FlockOperation::NonBlockingLockExclusive)
}

/// [`try_lock`] shared: any number of holders of the shared lock at once, `None` while one
/// holds it exclusively (and an exclusive [`try_lock`] is `None` while one holds it
/// shared). A build reads a stage's outputs under its shared lock, so that no other build
/// can rerun that stage meanwhile.
pub fn try_lock_shared(path: &Path) -> std::io::Result<Option<File>> {
    try_flock(path, FlockOperation::NonBlockingLockShared)
}

fn try_flock(path: &Path, operation: FlockOperation) -> std::io::Result<Option<File>> {
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .write(true)
        .open(path)?;
    match rustix::fs::flock(&file, operation) {
        Ok(()) => Ok(Some(file)),
        Err(rustix::io::Errno::WOULDBLOCK) => Ok(None),
        // A file system without locks: nothing to hold, and nothing another job can hold.
        Err(_) => Ok(Some(file)),
    }
}

/// Removes the file at `path` if it is a temporary that nobody writes any more: a regular
/// file (not a link) of the current user whose `flock` can be taken, which a live writer on
/// any host holds. Returns whether it was removed.
pub fn remove_if_dead(path: &Path) -> bool {
    use std::os::unix::fs::OpenOptionsExt;
    let Ok(meta) = std::fs::symlink_metadata(path) else {
        return false;
    };
    if !meta.file_type().is_file() || meta.uid() != rustix::process::geteuid().as_raw() {
        return false;
    }
    let Ok(file) = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags((rustix::fs::OFlags::NOFOLLOW | rustix::fs::OFlags::NONBLOCK).bits() as i32)
        .open(path)
    else {
        return false;
    };
    if rustix::fs::flock(&file, FlockOperation::NonBlockingLockExclusive).is_err() {
        return false;
    }
    // Still the file we locked (not one put at that name since)?
    let same = file
        .metadata()
        .is_ok_and(|m| m.dev() == meta.dev() && m.ino() == meta.ino());
    same && std::fs::remove_file(path).is_ok()
}

/// Removes the temporaries in `dir` whose names `matches` accepts and that nobody writes
/// any more ([`remove_if_dead`]); with `recurse`, in every folder below too. Returns how
/// many were removed.
pub fn remove_dead_temporaries_in(
    dir: &Path,
    matches: &dyn Fn(&str) -> bool,
    recurse: bool,
) -> usize {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return 0;
    };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        // file_type() does not follow links: a link to a folder is not walked into.
        let is_dir = e.file_type().is_ok_and(|t| t.is_dir());
        if is_dir && recurse {
            removed += remove_dead_temporaries_in(&e.path(), matches, true);
        } else if !is_dir && matches(&name) && remove_if_dead(&e.path()) {
            removed += 1;
        }
    }
    removed
}

/// Removes the temporaries of `path` (`.NAME.partial-*`) that killed writers left, so a
/// rerun starts clean; a live writer's file, on this host or another, is left alone.
/// Returns how many were removed.
pub fn remove_dead_temporaries(path: &Path) -> usize {
    let prefix = partial_prefix(path);
    remove_dead_temporaries_in(folder_of(path), &|n: &str| n.starts_with(&prefix), false)
}

/// Writes `path` through `write` into a temporary file, then renames it into place.
///
/// On any error the temporary file is removed and `path` is left as it was.
pub fn write_atomically<E>(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> Result<(), E>,
) -> Result<(), E>
where
    E: From<std::io::Error>,
{
    write_atomically_as(path, Durability::Synced, write)
}

/// When the data of a file written by [`write_atomically_as`] reaches the disk.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Durability {
    /// Before the file takes its name (each file synced on its own).
    Synced,
    /// When the writer of many files calls [`sync_file_system`] before it records them as
    /// complete (a capture's manifest after its thousands of images): one sync for all
    /// instead of one wait per file. The rename is atomic either way: no reader ever sees
    /// a half-written file under the name.
    Batched,
}

/// [`write_atomically`] with the data synced as `durability` says.
pub fn write_atomically_as<E>(
    path: &Path,
    durability: Durability,
    write: impl FnOnce(&mut BufWriter<File>) -> Result<(), E>,
) -> Result<(), E>
where
    E: From<std::io::Error>,
{
    let (tmp, file) = Temporary::for_target(path)?;
    let mut out = BufWriter::new(file);
    write(&mut out)?;
    let file = out.into_inner().map_err(|e| e.into_error())?;
    if durability == Durability::Synced {
        file.sync_data()?;
    }
    tmp.persist(path)?;
    Ok(())
}

/// Writes everything written to the file system that holds `dir` to its disk
/// (`syncfs`): what the files written [`Durability::Batched`] wait for.
pub fn sync_file_system(dir: &Path) -> std::io::Result<()> {
    let folder = File::open(dir)?;
    rustix::fs::syncfs(&folder)?;
    Ok(())
}

/// Writes bytes to `path` atomically.
pub fn write_bytes_atomically(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    write_atomically(path, |out| out.write_all(bytes))
}

/// Whether `a` and `b` name the same file (the same device and inode); false when either
/// does not exist.
pub fn same_file(a: &Path, b: &Path) -> bool {
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

/// Copies `from` to `to` through [`write_atomically`]. When both name the same file
/// (`to` is `from`, through another path or a link) nothing is written and `Ok(false)` is
/// returned; a plain copy would truncate the file it reads.
pub fn copy_atomically(from: &Path, to: &Path) -> std::io::Result<bool> {
    if same_file(from, to) {
        return Ok(false);
    }
    let mut src = File::open(from)?;
    write_atomically(to, |out| std::io::copy(&mut src, out).map(|_| ()))?;
    Ok(true)
}

/// Refuses what is not a regular file before it is opened: a FIFO would block the open and
/// `/dev/zero` would never end.
pub fn check_regular(path: &Path) -> std::io::Result<std::fs::Metadata> {
    let meta = std::fs::metadata(path)?;
    if !meta.is_file() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "not a regular file",
        ));
    }
    Ok(meta)
}

/// Reads the whole file `path` after [`check_regular`].
pub fn read_regular(path: &Path) -> std::io::Result<Vec<u8>> {
    check_regular(path)?;
    std::fs::read(path)
}

/// Reads the text file `path`, refusing what is not a regular file (a FIFO or `/dev/zero`
/// named as a scene or a mesh would block or never end) and files over `max_bytes`, before
/// reading more than that.
pub fn read_text_capped(path: &Path, max_bytes: u64) -> std::io::Result<String> {
    use std::io::Read;
    let meta = check_regular(path)?;
    let too_long = || {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("longer than the {max_bytes} bytes read from such a file"),
        )
    };
    if meta.len() > max_bytes {
        return Err(too_long());
    }
    let mut text = String::new();
    File::open(path)?
        .take(max_bytes + 1)
        .read_to_string(&mut text)?;
    if text.len() as u64 > max_bytes {
        return Err(too_long());
    }
    Ok(text)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    fn partials(dir: &Path) -> Vec<String> {
        std::fs::read_dir(dir)
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains(".partial-"))
            .collect()
    }

    #[test]
    fn batched_writes_take_their_names_whole_and_one_sync_covers_them() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("image.exr");
        write_bytes_atomically(&target, b"old").unwrap();
        write_atomically_as(&target, Durability::Batched, |out| out.write_all(b"new")).unwrap();
        assert_eq!(std::fs::read(&target).unwrap(), b"new");
        assert!(partials(dir.path()).is_empty());
        let failed: Result<(), std::io::Error> =
            write_atomically_as(&target, Durability::Batched, |out| {
                out.write_all(b"half")?;
                Err(std::io::Error::other("killed"))
            });
        assert!(failed.is_err());
        assert_eq!(std::fs::read(&target).unwrap(), b"new");
        assert!(partials(dir.path()).is_empty());
        sync_file_system(dir.path()).unwrap();
        let missing = sync_file_system(&dir.path().join("gone")).unwrap_err();
        assert_eq!(missing.kind(), std::io::ErrorKind::NotFound);
    }

    #[test]
    fn failed_writes_leave_the_old_file_and_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("out.txt");
        write_bytes_atomically(&target, b"good").unwrap();
        let failed: Result<(), std::io::Error> = write_atomically(&target, |out| {
            out.write_all(b"half")?;
            Err(std::io::Error::other("killed"))
        });
        assert!(failed.is_err());
        assert_eq!(std::fs::read(&target).unwrap(), b"good");
        assert!(partials(dir.path()).is_empty());
    }

    #[test]
    fn temporaries_are_unpredictable_private_and_never_follow_a_planted_link() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("m.material");
        let victim = dir.path().join("victim");
        std::fs::write(&victim, b"precious").unwrap();
        // The names the old code used: `.NAME.partial-PID`, for this process and others.
        for pid in [std::process::id(), 1, 2, 3] {
            std::os::unix::fs::symlink(
                &victim,
                dir.path().join(format!(".m.material.partial-{pid}")),
            )
            .unwrap();
        }
        let (tmp, _file) = Temporary::for_target(&target).unwrap();
        let name = tmp
            .path()
            .file_name()
            .unwrap()
            .to_string_lossy()
            .into_owned();
        assert!(name.starts_with(".m.material.partial-"), "{name}");
        assert!(
            name.contains(&format!("-{}-", std::process::id())),
            "{name}"
        );
        let mode = std::fs::metadata(tmp.path()).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600, "private until renamed");
        drop(tmp);
        write_bytes_atomically(&target, b"new").unwrap();
        assert_eq!(std::fs::read(&victim).unwrap(), b"precious");
        assert_eq!(std::fs::read(&target).unwrap(), b"new");
        // Renamed, it takes the umask as any output does.
        let mode = std::fs::symlink_metadata(&target)
            .unwrap()
            .permissions()
            .mode();
        assert_eq!(mode & 0o777, output_mode(0o666), "{mode:o}");
    }

    #[test]
    fn a_sweep_removes_only_unlocked_temporaries_of_this_user() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("s.resampled");
        // A live writer (its lock held), whatever its name says about its host and PID.
        let (live_tmp, _f) = Temporary::for_target(&target).unwrap();
        // A dead one: an old-style name whose PID runs here (this very process), and a
        // new-style name of another host, neither locked.
        let dead_here = dir
            .path()
            .join(format!(".s.resampled.partial-{}", std::process::id()));
        let dead_there = dir
            .path()
            .join(".s.resampled.partial-otherhost-1-abcdefghij");
        std::fs::write(&dead_here, b"x").unwrap();
        std::fs::write(&dead_there, b"x").unwrap();
        // A link is never a temporary to remove, nor what it points to.
        let victim = dir.path().join("victim");
        std::fs::write(&victim, b"precious").unwrap();
        std::os::unix::fs::symlink(&victim, dir.path().join(".s.resampled.partial-link")).unwrap();
        // Another user's temporary is never removed (only root can make one here).
        let theirs = dir
            .path()
            .join(".s.resampled.partial-otherhost-2-klmnopqrst");
        let other_user = rustix::process::geteuid().is_root() && {
            std::fs::write(&theirs, b"x").unwrap();
            std::os::unix::fs::chown(&theirs, Some(65534), Some(65534)).is_ok()
        };
        assert_eq!(remove_dead_temporaries(&target), 2);
        assert!(
            !other_user || theirs.exists(),
            "another user's file was removed"
        );
        let _ = std::fs::remove_file(&theirs);
        assert!(live_tmp.path().exists(), "a live writer's file stays");
        assert!(!dead_here.exists() && !dead_there.exists());
        assert!(victim.exists());
        drop(live_tmp);
        assert_eq!(
            partials(dir.path()),
            vec![".s.resampled.partial-link".to_string()]
        );
    }

    #[test]
    fn capped_reads_refuse_devices_and_long_files() {
        let dir = tempfile::tempdir().unwrap();
        let f = dir.path().join("s.toml");
        std::fs::write(&f, "a = 1\n").unwrap();
        assert_eq!(read_text_capped(&f, 6).unwrap(), "a = 1\n");
        assert!(
            read_text_capped(&f, 5)
                .unwrap_err()
                .to_string()
                .contains("longer than the 5")
        );
        assert!(read_text_capped(Path::new("/dev/zero"), 1 << 20).is_err());
        assert!(read_text_capped(dir.path(), 1 << 20).is_err());
    }

    #[test]
    fn copying_a_file_onto_itself_keeps_it() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.material");
        std::fs::write(&a, b"material bytes").unwrap();
        assert!(!copy_atomically(&a, &dir.path().join(".").join("a.material")).unwrap());
        let link = dir.path().join("l.material");
        std::os::unix::fs::symlink(&a, &link).unwrap();
        assert!(!copy_atomically(&a, &link).unwrap());
        assert_eq!(std::fs::read(&a).unwrap(), b"material bytes");
        let b = dir.path().join("b.material");
        assert!(copy_atomically(&a, &b).unwrap());
        assert_eq!(std::fs::read(&b).unwrap(), b"material bytes");
    }

    #[test]
    fn abandoning_removes_every_live_temporary() {
        // Run in a child process: abandoning locks the registry for good.
        if std::env::var_os("BTF_IO_ABANDON_CHILD").is_none() {
            let dir = tempfile::tempdir().unwrap();
            let status = std::process::Command::new(std::env::current_exe().unwrap())
                .args([
                    "--exact",
                    "io::tests::abandoning_removes_every_live_temporary",
                    "--nocapture",
                ])
                .env("BTF_IO_ABANDON_CHILD", dir.path())
                .status()
                .unwrap();
            assert!(status.success());
            assert!(
                partials(dir.path()).is_empty(),
                "{:?}",
                partials(dir.path())
            );
            assert!(dir.path().join("kept.txt").exists());
            return;
        }
        let dir = PathBuf::from(std::env::var_os("BTF_IO_ABANDON_CHILD").unwrap());
        write_bytes_atomically(&dir.join("kept.txt"), b"done").unwrap();
        let (_a, mut f) = Temporary::for_target(&dir.join("a.bin")).unwrap();
        f.write_all(&[7u8; 1000]).unwrap();
        let (_b, _) = Temporary::for_target(&dir.join("b.bin")).unwrap();
        let removed = abandon_live_temporaries();
        assert_eq!(removed.len(), 2, "{removed:?}");
        assert!(removed.iter().any(|(_, len)| *len == 1000));
        std::process::exit(0);
    }
}
