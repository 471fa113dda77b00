//! What the end-to-end tests share: running the command line in-process, and scratch folders.

use clap::Parser;
use dcbf_trainer::{run, Cli};
use std::path::{Path, PathBuf};

/// Runs `trainer ARGS...` in-process and returns what it printed.
pub fn trainer(args: &[&str]) -> anyhow::Result<String> {
    let cli = Cli::try_parse_from(["trainer"].iter().chain(args)).expect("valid flags");
    let mut out = Vec::new();
    run(&cli, &mut out)?;
    Ok(String::from_utf8(out).unwrap())
}

/// Runs `trainer SUBCOMMAND ARGS...` in-process and returns what it printed.
pub fn subcommand(name: &str, args: &[&str]) -> anyhow::Result<String> {
    let all: Vec<&str> = std::iter::once(name).chain(args.iter().copied()).collect();
    trainer(&all)
}

/// A scratch folder, removed when dropped (at the end of the test that holds it, passed or
/// failed); it reads as the folder's path.
#[derive(Debug)]
pub struct ScratchDir(PathBuf);

impl std::ops::Deref for ScratchDir {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl AsRef<Path> for ScratchDir {
    fn as_ref(&self) -> &Path {
        &self.0
    }
}

impl Drop for ScratchDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// A scratch folder `dcbf-e2e-<name>-<pid>` in the system's temporary folder, removed first (not
/// created).
pub fn temp_dir(name: &str) -> ScratchDir {
    let dir = std::env::temp_dir().join(format!("dcbf-e2e-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    ScratchDir(dir)
}

/// [`temp_dir`], created empty.
pub fn fresh_dir(name: &str) -> ScratchDir {
    let dir = temp_dir(name);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Every file under `dir` with its bytes (empty when `dir` does not exist).
pub fn snapshot(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut files = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                files.push((p.clone(), std::fs::read(&p).unwrap()));
            }
        }
    }
    files.sort();
    files
}

/// A dataset of 4 expert episodes of 24 periods (3 train, 1 validation).
pub fn dataset(name: &str) -> ScratchDir {
    let dir = temp_dir(&format!("{name}-data"));
    trainer(&[
        "generate",
        "--out",
        dir.to_str().unwrap(),
        "--count",
        "4",
        "--periods",
        "24",
        "--seed",
        "3",
    ])
    .unwrap();
    dir
}

/// `train` on `data` with the tests' small settings (sequences of 5, batches of 4, 2 per epoch).
pub fn train_args<'a>(
    data: &'a str,
    model: &'a str,
    out: &'a str,
    epochs: &'a str,
) -> Vec<&'a str> {
    vec![
        "train",
        "--data",
        data,
        "--model",
        model,
        "--out",
        out,
        "--epochs",
        epochs,
        "--seq",
        "5",
        "--batch",
        "4",
        "--max-batches",
        "2",
    ]
}
