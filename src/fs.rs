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
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name =
        path.file_name().ok_or_else(|| Error::InvalidArgument(format!("{} is not a file path", path.display())))?;
    let tmp: PathBuf = dir.join(format!(".{}.tmp{}", name.to_string_lossy(), std::process::id()));
    let result = (|| {
        use std::io::Write;
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)?;
        sync_dir(dir)
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.map_err(io_err(path))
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
