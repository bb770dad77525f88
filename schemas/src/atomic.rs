//! Crash-safe outputs: a folder is written into a hidden sibling folder that is renamed into place only
//! when complete, so the target path never holds half a dataset; a single file beside existing ones is
//! written to a temporary sibling, synced and renamed over its target.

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
        let parent = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        std::fs::create_dir_all(&parent).map_err(|e| Error::io(&parent, e))?;
        let staging = parent.join(format!(
            ".{}.partial-{}",
            name.to_string_lossy(),
            std::process::id()
        ));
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

    /// Moves the finished folder into place (replacing an old one only after the new one is complete).
    pub fn commit(mut self) -> Result<PathBuf> {
        if self.target.exists() {
            let old = self.staging.with_extension("old");
            std::fs::rename(&self.target, &old).map_err(|e| Error::io(&self.target, e))?;
            std::fs::rename(&self.staging, &self.target).map_err(|e| Error::io(&self.target, e))?;
            std::fs::remove_dir_all(&old).map_err(|e| Error::io(&old, e))?;
        } else {
            std::fs::rename(&self.staging, &self.target).map_err(|e| Error::io(&self.target, e))?;
        }
        self.committed = true;
        Ok(self.target.clone())
    }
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
    if let Some(parent) = target.parent().filter(|p| !p.as_os_str().is_empty()) {
        std::fs::File::open(parent)
            .and_then(|d| d.sync_all())
            .map_err(|e| Error::io(parent, e))?;
    }
    Ok(())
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
