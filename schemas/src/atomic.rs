//! Crash-safe output folders: everything is written into a hidden sibling folder that is renamed into
//! place only when complete, so the target path never holds half a dataset.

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
}
