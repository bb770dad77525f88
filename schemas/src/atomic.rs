//! Crash-safe outputs: a folder is written into a hidden sibling folder, synced (every file and
//! folder), and swapped with the old one in one atomic exchange (`renameat2(RENAME_EXCHANGE)`), so at
//! every instant the target path holds the old folder or the whole new one, whatever kills the process;
//! a single file beside existing ones is written to a temporary sibling, synced and renamed over its
//! target. Staging folders a killed process left behind are removed by the next write to the same
//! target (and a folder a two-rename commit had moved aside is put back first).

use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// A folder being written that becomes `target` on [`StagedDir::commit`] and vanishes otherwise.
#[derive(Debug)]
pub struct StagedDir {
    target: PathBuf,
    staging: PathBuf,
    committed: bool,
}

impl StagedDir {
    /// Creates the staging folder beside `target`. An existing `target` is an error unless `overwrite`.
    pub fn create(target: &Path, overwrite: bool) -> Result<StagedDir> {
        if target.exists() && !overwrite {
            return Err(Error::format(
                target,
                "already exists; pass --overwrite to replace it",
            ));
        }
        let name = target
            .file_name()
            .ok_or_else(|| Error::format(target, "output path has no folder name"))?;
        let parent = parent_of(target);
        std::fs::create_dir_all(&parent).map_err(|e| Error::io(&parent, e))?;
        let prefix = format!(".{}.partial-", name.to_string_lossy());
        clean_stale(&parent, &prefix, target)?;
        let staging = parent.join(format!("{prefix}{}", std::process::id()));
        if staging.exists() {
            std::fs::remove_dir_all(&staging).map_err(|e| Error::io(&staging, e))?;
        }
        std::fs::create_dir(&staging).map_err(|e| Error::io(&staging, e))?;
        Ok(StagedDir {
            target: target.to_path_buf(),
            staging,
            committed: false,
        })
    }

    /// Where to write.
    pub fn path(&self) -> &Path {
        &self.staging
    }

    /// Syncs the finished folder and swaps it into place; the old one, if any, is then removed.
    pub fn commit(mut self) -> Result<PathBuf> {
        sync_tree(&self.staging)?;
        let parent = parent_of(&self.target);
        if self.target.exists() {
            match exchange(&self.staging, &self.target) {
                Ok(()) => {
                    sync_dir(&parent)?;
                    // The staging path now holds the old folder.
                    std::fs::remove_dir_all(&self.staging)
                        .map_err(|e| Error::io(&self.staging, e))?;
                }
                // A file system without the exchange: the old folder is moved aside first, and put
                // back by the next write if a crash comes between the two renames.
                Err(_) => {
                    let old = self.staging.with_extension("old");
                    std::fs::rename(&self.target, &old).map_err(|e| Error::io(&self.target, e))?;
                    std::fs::rename(&self.staging, &self.target)
                        .map_err(|e| Error::io(&self.target, e))?;
                    sync_dir(&parent)?;
                    std::fs::remove_dir_all(&old).map_err(|e| Error::io(&old, e))?;
                }
            }
        } else {
            std::fs::rename(&self.staging, &self.target).map_err(|e| Error::io(&self.target, e))?;
            sync_dir(&parent)?;
        }
        self.committed = true;
        Ok(self.target.clone())
    }
}

/// The folder `path` is in (`.` for a bare name).
fn parent_of(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// Swaps two paths in one step (Linux `renameat2` with `RENAME_EXCHANGE`).
fn exchange(a: &Path, b: &Path) -> std::io::Result<()> {
    use rustix::fs::{renameat_with, RenameFlags, CWD};
    renameat_with(CWD, a, CWD, b, RenameFlags::EXCHANGE).map_err(std::io::Error::from)
}

/// Flushes a folder's entries (a rename in it) to disk.
fn sync_dir(dir: &Path) -> Result<()> {
    std::fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(|e| Error::io(dir, e))
}

/// Flushes every file and folder under `root` to disk, folders after their contents.
fn sync_tree(root: &Path) -> Result<()> {
    for entry in std::fs::read_dir(root).map_err(|e| Error::io(root, e))? {
        let path = entry.map_err(|e| Error::io(root, e))?.path();
        if path.is_dir() {
            sync_tree(&path)?;
        } else {
            std::fs::File::open(&path)
                .and_then(|f| f.sync_all())
                .map_err(|e| Error::io(&path, e))?;
        }
    }
    sync_dir(root)
}

/// Whether the process that named a staging folder is gone (its pid has no `/proc` entry; where
/// there is no `/proc`, nothing counts as gone).
fn owner_is_gone(pid: &str) -> bool {
    Path::new("/proc/self").exists()
        && pid.parse::<u32>().is_ok_and(|pid| {
            pid != std::process::id() && !Path::new("/proc").join(pid.to_string()).exists()
        })
}

/// Removes the staging folders (`{prefix}{pid}`, `{prefix}{pid}.old`) of processes that are gone;
/// a `.old` folder (the previous version moved aside by a two-rename commit that never finished) is
/// moved back to `target` when nothing is there.
fn clean_stale(parent: &Path, prefix: &str, target: &Path) -> Result<()> {
    let Ok(entries) = std::fs::read_dir(parent) else {
        return Ok(());
    };
    let mut stale: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .filter(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            name.strip_prefix(prefix)
                .is_some_and(|rest| owner_is_gone(rest.trim_end_matches(".old")))
        })
        .map(|e| e.path())
        .collect();
    // The moved-aside old versions first, so one can be restored before the rest are removed.
    stale.sort_by_key(|p| p.extension().is_none_or(|e| e != "old"));
    for path in stale {
        let aside = path.extension().is_some_and(|e| e == "old");
        if aside && !target.exists() {
            std::fs::rename(&path, target).map_err(|e| Error::io(&path, e))?;
            sync_dir(parent)?;
        } else {
            std::fs::remove_dir_all(&path).map_err(|e| Error::io(&path, e))?;
        }
    }
    Ok(())
}

impl Drop for StagedDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = std::fs::remove_dir_all(&self.staging);
        }
    }
}

/// Writes the file at `target` through `write` (which gets a temporary path beside it), syncs it and
/// renames it into place: `target` holds the old file or the whole new one, never a part.
pub fn replace_file(target: &Path, write: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    let name = target
        .file_name()
        .ok_or_else(|| Error::format(target, "output path has no file name"))?;
    let temporary = target.with_file_name(format!(
        ".{}.partial-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let written = write(&temporary).and_then(|()| {
        std::fs::File::open(&temporary)
            .and_then(|f| f.sync_all())
            .map_err(|e| Error::io(&temporary, e))?;
        std::fs::rename(&temporary, target).map_err(|e| Error::io(target, e))
    });
    if written.is_err() {
        let _ = std::fs::remove_file(&temporary);
    }
    written?;
    sync_dir(&parent_of(target))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nothing_appears_until_commit_and_a_dropped_stage_leaves_nothing() {
        let dir = tempfile::tempdir().expect("tempdir");
        let target = dir.path().join("out");
        {
            let staged = StagedDir::create(&target, false).expect("stage");
            std::fs::write(staged.path().join("a"), b"1").expect("write");
            assert!(!target.exists());
        }
        assert!(!target.exists());
        assert_eq!(std::fs::read_dir(dir.path()).expect("ls").count(), 0);
        let staged = StagedDir::create(&target, false).expect("stage");
        std::fs::write(staged.path().join("a"), b"2").expect("write");
        staged.commit().expect("commit");
        assert_eq!(std::fs::read(target.join("a")).expect("read"), b"2");
        assert!(StagedDir::create(&target, false).is_err());
        let staged = StagedDir::create(&target, true).expect("overwrite");
        std::fs::write(staged.path().join("b"), b"3").expect("write");
        staged.commit().expect("commit");
        assert!(!target.join("a").exists() && target.join("b").exists());
    }

    #[test]
    fn stale_staging_folders_are_removed_and_a_moved_aside_version_is_restored() {
        let dir = tempfile::tempdir().expect("tempdir");
        let target = dir.path().join("out");
        // A pid no process has (above the kernel's pid_max of 2^22).
        let gone = dir.path().join(".out.partial-4194305");
        std::fs::create_dir(&gone).expect("mkdir");
        std::fs::write(gone.join("half"), b"x").expect("write");
        let aside = dir.path().join(".out.partial-4194306.old");
        std::fs::create_dir(&aside).expect("mkdir");
        std::fs::write(aside.join("a"), b"old").expect("write");
        let staged = StagedDir::create(&target, true).expect("stage");
        assert_eq!(std::fs::read(target.join("a")).expect("restored"), b"old");
        assert!(!gone.exists() && !aside.exists());
        std::fs::write(staged.path().join("a"), b"new").expect("write");
        staged.commit().expect("commit");
        assert_eq!(std::fs::read(target.join("a")).expect("read"), b"new");
        assert_eq!(std::fs::read_dir(dir.path()).expect("ls").count(), 1);
    }

    #[test]
    fn a_replaced_file_is_whole_and_a_failed_write_keeps_the_old_one() {
        let dir = tempfile::tempdir().expect("tempdir");
        let target = dir.path().join("f.bin");
        replace_file(&target, |p| {
            std::fs::write(p, b"old").map_err(|e| Error::io(p, e))
        })
        .expect("first");
        let failed = replace_file(&target, |p| {
            std::fs::write(p, b"half").map_err(|e| Error::io(p, e))?;
            Err(Error::invalid("writer", "stopped"))
        });
        assert!(failed.is_err());
        assert_eq!(std::fs::read(&target).expect("read"), b"old");
        assert_eq!(std::fs::read_dir(dir.path()).expect("ls").count(), 1);
        replace_file(&target, |p| {
            std::fs::write(p, b"new").map_err(|e| Error::io(p, e))
        })
        .expect("second");
        assert_eq!(std::fs::read(&target).expect("read"), b"new");
    }
}
