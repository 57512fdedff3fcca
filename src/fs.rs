//! File helpers, written once: atomic writes (temporary file, fsync, rename, folder fsync),
//! the non-empty-folder check for outputs, and I/O errors that name their path.

use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// Maps an I/O error to one that names `path`.
pub fn io_err(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io { path: path.to_path_buf(), source }
}

/// Writes `bytes` to `path` through a temporary file in the same folder and a rename, so a
/// crash or a full disk never leaves a half-written file under the final name.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<()> {
    write_atomically_then(path, bytes, || {})
}

/// [`write_atomically`], calling `before_rename` once the temporary file is complete.
pub fn write_atomically_then(path: &Path, bytes: &[u8], before_rename: impl FnOnce()) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name =
        path.file_name().ok_or_else(|| Error::InvalidArgument(format!("{} is not a file path", path.display())))?;
    let tmp: PathBuf = dir.join(format!(".{}{TEMP_MARK}{}", name.to_string_lossy(), std::process::id()));
    let result = (|| {
        use std::io::Write;
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        before_rename();
        std::fs::rename(&tmp, path)?;
        sync_dir(dir)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io_err(path))
}

/// Makes a complete temporary file `tmp` (written by another library, e.g. a figure) durable and
/// renames it to `path` in the same folder, as [`write_atomically`] does its own; on an error
/// the temporary file is removed.
pub fn rename_into_place(tmp: &Path, path: &Path) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let result = std::fs::File::open(tmp)
        .and_then(|f| f.sync_all())
        .and_then(|()| std::fs::rename(tmp, path))
        .and_then(|()| sync_dir(dir));
    if result.is_err() {
        let _ = std::fs::remove_file(tmp);
    }
    result.map_err(io_err(path))
}

/// Fills a temporary folder beside `out` with `fill`, then renames it to `out` (which must be
/// absent or empty), so a set of files that must agree appears whole or not at all; on an error
/// the temporary folder is removed and `out` untouched.
pub fn write_folder_atomically(out: &Path, fill: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
    require_empty_output(out, "choose another output folder")?;
    let name =
        out.file_name().ok_or_else(|| Error::InvalidArgument(format!("{} is not a folder path", out.display())))?;
    let parent = out.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).map_err(io_err(parent))?;
    let tmp = parent.join(format!(".{}{}{}", name.to_string_lossy(), TEMP_MARK, std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(io_err(&tmp))?;
    let result = fill(&tmp).and_then(|()| {
        if out.exists() {
            std::fs::remove_dir(out).map_err(io_err(out))?;
        }
        std::fs::rename(&tmp, out).map_err(io_err(out))?;
        sync_dir(parent).map_err(io_err(parent))
    });
    if result.is_err() {
        let _ = std::fs::remove_dir_all(&tmp);
    }
    result
}

/// What marks the temporary files of [`write_atomically`] (`.NAME.tmpPID`).
pub const TEMP_MARK: &str = ".tmp";

/// Removes the temporary files a killed process left in `dir` (never a finished file).
pub fn remove_stale_temporaries(dir: &Path) -> Result<usize> {
    let mut removed = 0;
    if !dir.is_dir() {
        return Ok(0);
    }
    for entry in std::fs::read_dir(dir).map_err(io_err(dir))? {
        let path = entry.map_err(io_err(dir))?.path();
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        if name.starts_with('.') && name.contains(TEMP_MARK) && path.is_file() {
            std::fs::remove_file(&path).map_err(io_err(&path))?;
            removed += 1;
        }
    }
    Ok(removed)
}

/// Makes a rename in `dir` durable (a no-op where folders cannot be opened, as on Windows).
pub fn sync_dir(dir: &Path) -> std::io::Result<()> {
    match std::fs::File::open(dir) {
        Ok(d) => d.sync_all().or(Ok(())),
        Err(_) => Ok(()),
    }
}

/// Whether `path` exists and holds something (an unreadable folder counts as not empty).
pub fn is_non_empty_dir(path: &Path) -> bool {
    path.exists() && std::fs::read_dir(path).map(|mut d| d.next().is_some()).unwrap_or(true)
}

/// Refuses an output folder that exists and is not empty, naming it and what to do.
pub fn require_empty_output(path: &Path, hint: &str) -> Result<()> {
    if is_non_empty_dir(path) {
        return Err(Error::InvalidArgument(format!("{} exists and is not empty; {hint}", path.display())));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::write_folder_atomically;

    /// A folder written as one unit appears whole, and a failure half-way leaves neither it
    /// nor its temporary folder behind; a non-empty folder is never overwritten.
    #[test]
    fn a_folder_appears_whole_or_not_at_all() {
        let root = std::env::temp_dir().join(format!("relmobnet-fs-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        let out = root.join("out");
        let failed = write_folder_atomically(&out, |dir| {
            std::fs::write(dir.join("a.txt"), "first half").unwrap();
            Err(crate::error::Error::InvalidArgument("the second half failed".into()))
        });
        assert!(failed.is_err());
        let left: Vec<_> = std::fs::read_dir(&root).unwrap().flatten().map(|e| e.file_name()).collect();
        assert!(left.is_empty(), "left behind after a failure: {left:?}");
        write_folder_atomically(&out, |dir| std::fs::write(dir.join("a.txt"), "whole").map_err(super::io_err(dir)))
            .unwrap();
        assert_eq!(std::fs::read_to_string(out.join("a.txt")).unwrap(), "whole");
        let again = write_folder_atomically(&out, |_| Ok(())).unwrap_err().to_string();
        assert!(again.contains("not empty"), "{again}");
        assert_eq!(std::fs::read_dir(&root).unwrap().count(), 1, "only the finished folder");
        std::fs::remove_dir_all(&root).unwrap();
    }
}
