//! Paths built from a dataset's own metadata, kept inside the dataset.
//!
//! A dataset from a stranger names its own files (`data_path`, `video_path`, feature keys put into
//! those templates, the entries of a zarr store). Every such path must resolve inside the dataset's
//! root: no absolute path, no `..` that climbs out, no symlink that points out (unless the process
//! was told to follow them, [`set_follow_symlinks`]), and never a device, FIFO or socket, whose read
//! could hang. A Hugging Face Hub cache is a tree of symlinks from `snapshots/<revision>/` into the
//! repository's `blobs/`: a link that stays inside that repository folder is accepted.

use std::path::{Component, Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};

use crate::{Error, Result};

static FOLLOW_SYMLINKS: AtomicBool = AtomicBool::new(false);

/// Lets symlinks point anywhere (`--follow-symlinks`); set once, first thing in `main`.
pub fn set_follow_symlinks(follow: bool) {
    FOLLOW_SYMLINKS.store(follow, Ordering::Relaxed);
}

fn follows_symlinks() -> bool {
    FOLLOW_SYMLINKS.load(Ordering::Relaxed)
}

fn refuse(key: &str, path: impl Into<PathBuf>, why: impl Into<String>) -> Error {
    Error::Confined {
        key: key.to_string(),
        path: path.into(),
        why: why.into(),
    }
}

/// `relative` (a path the metadata under `key` names) joined onto `root`, refused when it is
/// absolute or climbs out of `root`; then checked on disk as [`check_file`] does.
pub fn join(root: &Path, relative: &str, key: &str) -> Result<PathBuf> {
    let path = Path::new(relative);
    let mut depth = 0usize;
    for component in path.components() {
        match component {
            Component::Prefix(_) | Component::RootDir => {
                return Err(refuse(
                    key,
                    path,
                    "an absolute path: a dataset's paths are relative to its root",
                ))
            }
            Component::ParentDir if depth == 0 => {
                return Err(refuse(
                    key,
                    path,
                    format!("`..` climbs out of the dataset {}", root.display()),
                ))
            }
            Component::ParentDir => depth -= 1,
            Component::Normal(_) => depth += 1,
            Component::CurDir => {}
        }
    }
    let joined = root.join(path);
    check_file(root, &joined, key)?;
    Ok(joined)
}

/// Checks an existing `path` under `root` (named by `key` in errors): a regular file, or a folder,
/// whose symlinks resolve inside the dataset (or its Hub cache repository). A path that does not
/// exist passes: its reader reports it missing.
pub fn check_file(root: &Path, path: &Path, key: &str) -> Result<()> {
    let Ok(link) = std::fs::symlink_metadata(path) else {
        return Ok(());
    };
    if !follows_symlinks() && (link.file_type().is_symlink() || has_linked_parent(root, path)) {
        let target = std::fs::canonicalize(path).map_err(|e| Error::io(path, e))?;
        let base = allowed_base(root)?;
        if !target.starts_with(&base) {
            return Err(refuse(
                key,
                path,
                format!(
                    "a symlink to {}, outside {} (pass --follow-symlinks to read it)",
                    target.display(),
                    base.display()
                ),
            ));
        }
    }
    let kind = std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .file_type();
    if kind.is_file() || kind.is_dir() {
        Ok(())
    } else {
        Err(not_regular(key, path))
    }
}

fn not_regular(key: &str, path: &Path) -> Error {
    refuse(
        key,
        path,
        "not a regular file (a device, FIFO or socket is never read)",
    )
}

/// Whether a folder between `root` and `path` is a symlink.
fn has_linked_parent(root: &Path, path: &Path) -> bool {
    let Ok(rest) = path.strip_prefix(root) else {
        return false;
    };
    let mut at = root.to_path_buf();
    let parts: Vec<_> = rest.components().collect();
    parts.iter().take(parts.len().saturating_sub(1)).any(|c| {
        at.push(c);
        std::fs::symlink_metadata(&at).is_ok_and(|m| m.file_type().is_symlink())
    })
}

/// The folder a symlink under `root` may point into: the canonical root, or for a Hub cache
/// snapshot (`<repo>/snapshots/<revision>`, beside `<repo>/blobs`) the repository folder.
fn allowed_base(root: &Path) -> Result<PathBuf> {
    let root = std::fs::canonicalize(root).map_err(|e| Error::io(root, e))?;
    let repo = root
        .parent()
        .filter(|p| p.file_name().is_some_and(|n| n == "snapshots"))
        .and_then(Path::parent)
        .filter(|repo| repo.join("blobs").is_dir());
    Ok(repo.map_or(root.clone(), Path::to_path_buf))
}

/// Every entry of the tree under `root` (a zarr store, named by `key` in errors) checked as
/// [`check_file`] does; symlinked folders are checked, not entered.
pub fn check_tree(root: &Path, key: &str) -> Result<()> {
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).map_err(|e| Error::io(&dir, e))? {
            let entry = entry.map_err(|e| Error::io(&dir, e))?;
            let path = entry.path();
            // The folders above were checked on the way down, so only the entry itself: its kind
            // as the listing gives it (no stat), and a symlink resolved as `check_file` does.
            let kind = entry.file_type().map_err(|e| Error::io(&path, e))?;
            if kind.is_symlink() {
                check_file(root, &path, key)?;
            } else if kind.is_dir() {
                stack.push(path);
            } else if !kind.is_file() {
                return Err(not_regular(key, &path));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lexical_escapes_are_refused_and_inner_dots_accepted() {
        let root = tempfile::tempdir().expect("tempdir");
        let refused = |p: &str| join(root.path(), p, "data_path").is_err();
        assert!(refused("../outside/secret.parquet"));
        assert!(refused("/etc/passwd"));
        assert!(refused("data/../../x.parquet"));
        let ok = join(
            root.path(),
            "data/chunk-000/../chunk-001/./file.parquet",
            "data_path",
        )
        .expect("stays inside");
        assert!(ok.starts_with(root.path()));
    }

    #[test]
    fn errors_name_the_key_and_the_path() {
        let root = tempfile::tempdir().expect("tempdir");
        let message = join(root.path(), "../x.parquet", "video_path")
            .expect_err("refused")
            .to_string();
        assert!(message.contains("video_path"), "{message}");
        assert!(message.contains("../x.parquet"), "{message}");
    }
}
