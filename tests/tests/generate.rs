//! `trainer generate` end to end: a small expert dataset, its checks, resuming, and bad files.

use clap::Parser;
use dcbf_trainer::dataset::{load, sha256_hex};
use dcbf_trainer::{run, Cli};
use std::fs;
use std::path::PathBuf;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dcbf-e2e-gen-{name}-{}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    dir
}

fn generate(args: &[&str]) -> anyhow::Result<String> {
    let cli = Cli::try_parse_from(["trainer", "generate"].iter().chain(args)).expect("valid flags");
    let mut out = Vec::new();
    run(&cli, &mut out)?;
    Ok(String::from_utf8(out).unwrap())
}

#[test]
fn a_small_dataset_is_safe_complete_resumable_and_checked() {
    let dir = temp_dir("small");
    let d = dir.to_str().unwrap();
    let report = generate(&[
        "--out",
        d,
        "--episodes",
        "4",
        "--steps",
        "60",
        "--seed",
        "5",
    ])
    .unwrap();
    assert!(report.contains("(0 resumed)"), "{report}");
    let ds = load(&dir).unwrap();
    assert_eq!(ds.episodes.len(), 4);
    for (e, f) in ds.episodes.iter().zip(&ds.manifest.files) {
        assert_eq!(e.steps(), 60);
        assert_eq!(e.lidar.len(), 60 * 100);
        // Safe at every 0.01 s sample, not only at the nodes, and within the bounds.
        assert!(f.min_b >= 0.0, "{}: min b {}", f.name, f.min_b);
        assert!(f.max_bound_violation <= 1e-12, "{}", f.name);
        assert!(e
            .u
            .chunks(2)
            .all(|u| u[0].abs() <= 0.5 + 1e-12 && u[1].abs() <= 4.0 + 1e-12));
        // u_next is the next row's u.
        assert_eq!(&e.u_next[..2 * 59], &e.u[2..]);
        assert!((e.t[59] - 5.9).abs() < 1e-9);
    }

    // Resume: drop one finished episode; a rerun regenerates it and keeps the others.
    let before = fs::read(dir.join("episodes/0002.safetensors")).unwrap();
    fs::remove_file(dir.join("episodes/0002.json")).unwrap();
    let report = generate(&[
        "--out",
        d,
        "--episodes",
        "4",
        "--steps",
        "60",
        "--seed",
        "5",
    ])
    .unwrap();
    assert!(report.contains("(3 resumed)"), "{report}");
    assert_eq!(
        fs::read(dir.join("episodes/0002.safetensors")).unwrap(),
        before,
        "seeded: the same bytes"
    );

    // Other settings in the same folder are refused without --force.
    let err = generate(&[
        "--out",
        d,
        "--episodes",
        "4",
        "--steps",
        "50",
        "--seed",
        "5",
    ])
    .unwrap_err();
    assert!(err.to_string().contains("--force"), "{err}");
    assert!(load(&dir).is_ok(), "the refused run changed nothing");

    // A truncated episode file is a clear error naming it.
    let path = dir.join("episodes/0001.safetensors");
    let bytes = fs::read(&path).unwrap();
    fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let err = format!("{:#}", load(&dir).unwrap_err());
    assert!(
        err.contains("0001.safetensors") && err.contains("SHA-256"),
        "{err}"
    );
    // ... and so is one that matches its hash but not the manifest's shapes.
    let manifest_path = dir.join("manifest.json");
    let mut manifest: serde_json::Value =
        serde_json::from_slice(&fs::read(&manifest_path).unwrap()).unwrap();
    fs::write(&path, &bytes).unwrap();
    manifest["steps"] = serde_json::json!(61);
    fs::write(&manifest_path, serde_json::to_vec(&manifest).unwrap()).unwrap();
    let err = format!("{:#}", load(&dir).unwrap_err());
    assert!(err.contains("shape"), "{err}");
    manifest["steps"] = serde_json::json!(60);
    manifest["version"] = serde_json::json!(9);
    fs::write(&manifest_path, serde_json::to_vec(&manifest).unwrap()).unwrap();
    assert!(format!("{:#}", load(&dir).unwrap_err()).contains("version 9"));
    assert_eq!(
        sha256_hex(b""),
        "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
    );
    let _ = fs::remove_dir_all(&dir);
}
