//! Files the commands write: atomically (temporary file, then rename) and never over data they
//! did not create unless told to.

use anyhow::{bail, Context};
use std::fs;
use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` through a temporary file in the same folder, renamed into place.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    let dir = path.parent().unwrap_or(Path::new("."));
    fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let name = path
        .file_name()
        .with_context(|| format!("{} has no file name", path.display()))?
        .to_string_lossy();
    let tmp = dir.join(format!(".{name}.{}.tmp", std::process::id()));
    let result = (|| {
        let mut f =
            fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
        f.write_all(bytes)
            .and_then(|()| f.sync_all())
            .with_context(|| format!("writing {}", tmp.display()))?;
        fs::rename(&tmp, path).with_context(|| format!("renaming into {}", path.display()))
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Makes sure `dir` can receive a command's output: it must not exist, or be empty, or `force`
/// must be given. Creates it.
pub fn prepare_output_dir(dir: &Path, force: bool) -> anyhow::Result<()> {
    check_output_dir(dir, force)?;
    fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))
}

/// The check of [`prepare_output_dir`] alone, creating nothing (for commands that read their
/// inputs before they write).
pub fn check_output_dir(dir: &Path, force: bool) -> anyhow::Result<()> {
    if dir.exists() {
        if !dir.is_dir() {
            bail!("{} exists and is not a directory", dir.display());
        }
        let non_empty = fs::read_dir(dir)
            .with_context(|| format!("reading {}", dir.display()))?
            .next()
            .is_some();
        if non_empty && !force {
            bail!(
                "{} already holds data; pass --force to write into it",
                dir.display()
            );
        }
    }
    Ok(())
}

/// Reads a whole file, with its name in the error.
pub fn read(path: &Path) -> anyhow::Result<Vec<u8>> {
    fs::read(path).with_context(|| format!("reading {}", path.display()))
}
