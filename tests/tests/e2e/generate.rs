//! `trainer generate` end to end: a small expert dataset, its checks, resuming, and bad files.

use clap::Parser;
use dcbf_trainer::dataset::{load, sha256_hex};
use dcbf_trainer::Cli;
use std::fs;

fn temp_dir(name: &str) -> super::common::ScratchDir {
    super::common::temp_dir(&format!("gen-{name}"))
}

fn generate(args: &[&str]) -> anyhow::Result<String> {
    super::common::subcommand("generate", args)
}

#[test]
fn a_small_dataset_is_safe_complete_resumable_and_checked() {
    let dir = temp_dir("small");
    let d = dir.to_str().unwrap();
    let report = generate(&["--out", d, "--count", "4", "--periods", "60", "--seed", "5"]).unwrap();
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
    let report = generate(&["--out", d, "--count", "4", "--periods", "60", "--seed", "5"]).unwrap();
    assert!(report.contains("(3 resumed)"), "{report}");
    assert_eq!(
        fs::read(dir.join("episodes/0002.safetensors")).unwrap(),
        before,
        "seeded: the same bytes"
    );

    // Other settings in the same folder are refused without --force.
    let err =
        generate(&["--out", d, "--count", "4", "--periods", "50", "--seed", "5"]).unwrap_err();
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

#[test]
fn the_footprint_expert_keeps_the_body_off_and_a_dataset_keeps_its_mode() {
    let fp = temp_dir("footprint");
    let f = fp.to_str().unwrap();
    let args = [
        "--out",
        f,
        "--count",
        "2",
        "--periods",
        "25",
        "--seed",
        "3",
        "--barrier",
        "footprint",
    ];
    let report = generate(&args).unwrap();
    assert!(
        report.contains("footprint expert (disk r + 2.69 m): contacts 0/2"),
        "{report}"
    );
    let marker: serde_json::Value =
        serde_json::from_slice(&fs::read(fp.join("generate.json")).unwrap()).unwrap();
    assert_eq!(marker["barrier"], "footprint");
    let ds = load(&fp).unwrap();
    assert_eq!(ds.episodes.len(), 2);
    for i in 0..2 {
        let side: serde_json::Value =
            serde_json::from_slice(&fs::read(fp.join(format!("episodes/{i:04}.json"))).unwrap())
                .unwrap();
        assert_eq!(side["footprint"]["contact"], false, "{side}");
        // The centre stayed outside the enlarged disk: every point of the car outside the
        // paper's disk, at every 0.01 s sample.
        let body = side["footprint"]["min_b_body"].as_f64().unwrap();
        assert!(body >= 0.0, "episode {i}: {side}");
        // ... which keeps the paper's b (the centre's) well above zero: (r + 2.69)² − r².
        assert!(
            side["min_b"].as_f64().unwrap() >= 2.0 * 15.5 * 2.69,
            "{side}"
        );
    }
    // Resumed in the same mode: nothing to redo.
    assert!(generate(&args).unwrap().contains("(2 resumed)"));

    // A disk dataset is not resumed as a footprint one (nor the other way round).
    let disk = temp_dir("disk-mode");
    let d = disk.to_str().unwrap();
    let disk_args = ["--out", d, "--count", "2", "--periods", "25", "--seed", "3"];
    generate(&disk_args).unwrap();
    let marker = fs::read(disk.join("generate.json")).unwrap();
    assert!(!String::from_utf8_lossy(&marker).contains("barrier"));
    let before = fs::read(disk.join("episodes/0000.safetensors")).unwrap();
    let mut fp_args = disk_args.to_vec();
    fp_args.extend(["--barrier", "footprint"]);
    let err = generate(&fp_args).unwrap_err().to_string();
    assert!(
        err.contains("holds a disk-mode dataset")
            && err.contains("--barrier footprint")
            && err.contains("--force"),
        "{err}"
    );
    assert_eq!(fs::read(disk.join("generate.json")).unwrap(), marker);
    assert_eq!(
        fs::read(disk.join("episodes/0000.safetensors")).unwrap(),
        before
    );
    let err = generate(&args[..8]).unwrap_err().to_string();
    assert!(err.contains("holds a footprint-mode dataset"), "{err}");
    // With --force it starts over in the asked mode.
    fp_args.push("--force");
    assert!(generate(&fp_args).unwrap().contains("(0 resumed)"));
    assert_ne!(
        fs::read(disk.join("episodes/0000.safetensors")).unwrap(),
        before,
        "the footprint expert drives differently"
    );
    let _ = fs::remove_dir_all(&fp);
    let _ = fs::remove_dir_all(&disk);
}

#[test]
fn footprint_starts_from_a_file_are_checked_against_the_footprint_start_set() {
    let dir = temp_dir("fp-file");
    fs::create_dir_all(&dir).unwrap();
    let path = dir.join("s.json");
    // The centre outside the paper's disk, a front corner inside the footprint's.
    fs::write(
        &path,
        r#"{"scenarios": [{"ego": {"px": -40, "py": 0}}, {"ego": {"px": -15.6, "py": -12, "v": 10}}]}"#,
    )
    .unwrap();
    let out = dir.join("data");
    let err = format!(
        "{:#}",
        generate(&[
            "--out",
            out.to_str().unwrap(),
            "--count",
            "2",
            "--periods",
            "5",
            "--scenarios",
            path.to_str().unwrap(),
            "--barrier",
            "footprint",
        ])
        .unwrap_err()
    );
    assert!(
        err.contains("scenario 1: unsafe start") && err.contains("corner"),
        "{err}"
    );
    assert!(!out.exists());
    // Inside the footprint's start set (beside the vehicle, at its speed; a cruising law just
    // faster or slower passes it) but with the centre inside the expert's enlarged disk: the
    // expert could not keep the body out.
    fs::write(
        &path,
        r#"{"scenarios": [{"ego": {"px": 0, "py": 5.3, "v": 10}, "obstacle": {"x": 0, "y": 0, "v": 10}}]}"#,
    )
    .unwrap();
    let err = format!(
        "{:#}",
        generate(&[
            "--out",
            out.to_str().unwrap(),
            "--count",
            "1",
            "--periods",
            "5",
            "--scenarios",
            path.to_str().unwrap(),
            "--barrier",
            "footprint",
        ])
        .unwrap_err()
    );
    assert!(
        err.contains("scenario 0: the footprint expert needs the ego's centre outside its disk of radius r + half-diagonal = 18.19 m"),
        "{err}"
    );
    assert!(!out.exists());
    let _ = fs::remove_dir_all(&dir);
}

/// `--starts wide`: the expert from the five start families, every episode safe at every
/// 0.01 s sample; the manifest says so and names each episode's family, a rerun resumes, a
/// default dataset's manifest is unchanged by the option, and a scenario file excludes it.
#[test]
fn wide_starts_give_a_safe_dataset_from_every_family() {
    let dir = temp_dir("wide");
    let d = dir.to_str().unwrap();
    let args = [
        "--out",
        d,
        "--starts",
        "wide",
        "--count",
        "10",
        "--periods",
        "30",
        "--seed",
        "2",
    ];
    let report = generate(&args).unwrap();
    for family in ["behind", "beside", "boundary", "ahead", "after-drag"] {
        assert!(report.contains(&format!("  {family}: ")), "{report}");
    }
    let ds = load(&dir).unwrap();
    assert_eq!(ds.manifest.config.starts.as_deref(), Some("wide"));
    let families: Vec<&str> = ds
        .manifest
        .files
        .iter()
        .map(|f| f.family.as_deref().unwrap())
        .collect();
    assert_eq!(
        families,
        [
            "behind",
            "beside",
            "boundary",
            "ahead",
            "after-drag",
            "behind",
            "beside",
            "boundary",
            "behind",
            "ahead"
        ]
    );
    for f in &ds.manifest.files {
        assert!(f.min_b >= -1e-3, "{}: min b {}", f.name, f.min_b);
    }
    assert!(generate(&args).unwrap().contains("(10 resumed)"));
    // The default sampler's dataset has neither field.
    let plain = temp_dir("plain");
    let p = plain.to_str().unwrap();
    generate(&["--out", p, "--count", "2", "--periods", "10"]).unwrap();
    let text = fs::read_to_string(plain.join("manifest.json")).unwrap();
    assert!(
        !text.contains("starts") && !text.contains("family"),
        "{text}"
    );
    let e = Cli::try_parse_from([
        "trainer",
        "generate",
        "--out",
        p,
        "--starts",
        "wide",
        "--scenarios",
        "f.json",
    ]);
    assert!(e.is_err(), "--starts wide and --scenarios conflict");
    let _ = fs::remove_dir_all(&dir);
    let _ = fs::remove_dir_all(&plain);
}
