//! The bad-input suite: for each subcommand and each file it reads — missing, empty, truncated,
//! wrong version, wrong shapes, non-finite or out-of-range values, unknown fields — and for an
//! output that already holds data, the command fails (the binary then exits 1: see
//! `trainer/tests/exit_codes.rs`), the message names the file and the entry, and nothing that
//! existed before is changed.

use std::fs;
use std::path::{Path, PathBuf};

use super::common::{snapshot, trainer};

fn temp_dir(name: &str) -> super::common::ScratchDir {
    super::common::fresh_dir(&format!("bad-{name}"))
}

/// Runs `args`, expects an error whose message holds every `needle`, and checks that `watched`
/// (a folder or file) is byte for byte as before.
fn refused(args: &[&str], needles: &[&str], watched: &Path) {
    let before = snapshot(watched);
    let existed = watched.exists();
    let e = match trainer(args) {
        Ok(out) => panic!("{args:?} succeeded: {out}"),
        Err(e) => format!("{e:#}"),
    };
    for n in needles {
        assert!(e.contains(n), "{args:?}: message lacks `{n}`: {e}");
    }
    assert_eq!(e.lines().count(), 1, "one line: {e}");
    assert_eq!(
        watched.exists(),
        existed,
        "{args:?} created {}",
        watched.display()
    );
    assert_eq!(
        snapshot(watched),
        before,
        "{args:?} changed {}",
        watched.display()
    );
}

const GOOD_SCENARIO: &str = r#"{"scenarios": [{"ego": {"px": -30, "py": 0}, "obstacle": {"x": 0, "y": 0, "v": 10}, "seed": 1}]}"#;

#[test]
fn every_command_names_the_bad_scenario_file_and_entry() {
    let dir = temp_dir("scen");
    let out = dir.join("out");
    let o = out.to_str().unwrap();
    let cases: Vec<(&str, Vec<u8>, Vec<&str>)> = vec![
        ("empty.json", vec![], vec!["empty.json"]),
        (
            "truncated.json",
            GOOD_SCENARIO.as_bytes()[..40].to_vec(),
            vec!["truncated.json"],
        ),
        (
            "not-json.json",
            b"\x00\xffgarbage".to_vec(),
            vec!["not-json.json"],
        ),
        (
            "unknown.json",
            GOOD_SCENARIO.replace("\"seed\"", "\"sede\"").into_bytes(),
            vec!["unknown.json", "scenario 0", "sede"],
        ),
        (
            "huge.json",
            GOOD_SCENARIO.replace("-30", "-1e999").into_bytes(),
            vec!["huge.json"],
        ),
        (
            "inside.json",
            GOOD_SCENARIO.replace("-30", "-3").into_bytes(),
            vec!["inside.json", "scenario 0"],
        ),
        (
            "none.json",
            br#"{"scenarios": []}"#.to_vec(),
            vec!["none.json", "no scenario"],
        ),
    ];
    for (name, bytes, needles) in &cases {
        let p = dir.join(name);
        fs::write(&p, bytes).unwrap();
        let f = p.to_str().unwrap();
        refused(
            &[
                "simulate",
                "--scenarios",
                f,
                "--controller",
                "dcbf",
                "--out",
                o,
            ],
            needles,
            &out,
        );
        refused(
            &["generate", "--scenarios", f, "--count", "1", "--out", o],
            needles,
            &out,
        );
        refused(
            &[
                "eval",
                "--models",
                "../www/models",
                "--scenarios",
                f,
                "--out",
                o,
            ],
            needles,
            &out,
        );
    }
    let missing = dir.join("missing.json");
    refused(
        &[
            "simulate",
            "--scenarios",
            missing.to_str().unwrap(),
            "--controller",
            "nmpc",
            "--out",
            o,
        ],
        &["missing.json"],
        &out,
    );
}

/// A copy of the shipped dCBF model with `edit` applied to its files.
fn model_copy(dir: &Path, name: &str, edit: impl Fn(&mut Vec<u8>, &mut Vec<u8>)) -> PathBuf {
    let m = dir.join(name);
    fs::create_dir_all(&m).unwrap();
    let mut json = fs::read("../www/models/dcbf/model.json").unwrap();
    let mut st = fs::read("../www/models/dcbf/model.safetensors").unwrap();
    edit(&mut json, &mut st);
    fs::write(m.join("model.json"), json).unwrap();
    fs::write(m.join("model.safetensors"), st).unwrap();
    m
}

fn replace(bytes: &mut Vec<u8>, from: &str, to: &str) {
    let s = String::from_utf8(bytes.clone()).unwrap();
    assert!(s.contains(from), "{from}");
    *bytes = s.replacen(from, to, 1).into_bytes();
}

#[test]
fn every_command_names_the_bad_model_file_and_entry() {
    let dir = temp_dir("model");
    let scen = dir.join("s.json");
    fs::write(&scen, GOOD_SCENARIO).unwrap();
    let s = scen.to_str().unwrap();
    let out = dir.join("out");
    let o = out.to_str().unwrap();
    let nan_weight = |_: &mut Vec<u8>, st: &mut Vec<u8>| {
        // The first weight of the data section (after the 8-byte length and the JSON header).
        let header = u64::from_le_bytes(st[..8].try_into().unwrap()) as usize;
        st[8 + header..8 + header + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    };
    let models: Vec<(PathBuf, Vec<&str>)> = vec![
        (
            model_copy(&dir, "version", |j, _| {
                replace(j, "\"version\": 1", "\"version\": 7")
            }),
            vec!["version"],
        ),
        (
            model_copy(&dir, "unknown", |j, _| {
                replace(j, "\"kind\"", "\"flavour\": 1, \"kind\"")
            }),
            vec!["flavour"],
        ),
        (
            model_copy(&dir, "shape", |j, _| replace(j, "128", "127")),
            vec!["l0.weight"],
        ),
        (
            model_copy(&dir, "truncated", |_, st| st.truncate(st.len() / 2)),
            vec!["safetensors"],
        ),
        (
            model_copy(&dir, "empty", |_, st| st.clear()),
            vec!["safetensors"],
        ),
        (model_copy(&dir, "nan", nan_weight), vec!["non-finite"]),
        (
            model_copy(&dir, "badjson", |j, _| j.truncate(30)),
            vec!["model"],
        ),
    ];
    for (m, needles) in &models {
        let name = m.file_name().unwrap().to_str().unwrap().to_string();
        let mut needles = needles.clone();
        needles.push(&name);
        let reference = format!("model:{}", m.display());
        refused(
            &[
                "simulate",
                "--scenarios",
                s,
                "--controller",
                "dcbf",
                "--reference",
                &reference,
                "--out",
                o,
            ],
            &needles,
            &out,
        );
        // eval reads DIR/dcbf and DIR/node.
        let both = dir.join(format!("both-{name}"));
        fs::create_dir_all(&both).unwrap();
        let _ = fs::remove_dir_all(both.join("dcbf"));
        fs::create_dir_all(both.join("dcbf")).unwrap();
        for f in ["model.json", "model.safetensors"] {
            fs::copy(m.join(f), both.join("dcbf").join(f)).unwrap();
        }
        let _ = fs::create_dir_all(both.join("node"));
        for f in ["model.json", "model.safetensors"] {
            fs::copy(
                Path::new("../www/models/node").join(f),
                both.join("node").join(f),
            )
            .unwrap();
        }
        refused(
            &[
                "eval",
                "--models",
                both.to_str().unwrap(),
                "--count",
                "1",
                "--out",
                o,
            ],
            &needles,
            &out,
        );
    }
    let nowhere = dir.join("absent");
    refused(
        &[
            "simulate",
            "--scenarios",
            s,
            "--controller",
            "node",
            "--reference",
            &format!("model:{}", nowhere.display()),
            "--out",
            o,
        ],
        &["absent", "model.json"],
        &out,
    );
}

#[test]
fn train_names_the_bad_dataset_file_and_entry() {
    let dir = temp_dir("data");
    let data = dir.join("data");
    trainer(&[
        "generate",
        "--out",
        data.to_str().unwrap(),
        "--count",
        "3",
        "--periods",
        "12",
        "--seed",
        "2",
    ])
    .unwrap();
    let out = dir.join("out");
    let o = out.to_str().unwrap();
    let variant = |name: &str, edit: &dyn Fn(&Path)| -> PathBuf {
        let d = dir.join(name);
        fs::create_dir_all(d.join("episodes")).unwrap();
        for (p, bytes) in snapshot(&data) {
            fs::write(d.join(p.strip_prefix(&data).unwrap()), bytes).unwrap();
        }
        edit(&d);
        d
    };
    let edit_manifest = |from: &'static str, to: &'static str| {
        move |d: &Path| {
            let m = d.join("manifest.json");
            let mut b = fs::read(&m).unwrap();
            replace(&mut b, from, to);
            fs::write(m, b).unwrap();
        }
    };
    let cases: Vec<(PathBuf, Vec<&str>)> = vec![
        (
            variant(
                "version",
                &edit_manifest("\"version\": 1", "\"version\": 3"),
            ),
            vec!["manifest.json", "version"],
        ),
        (
            variant(
                "unknown",
                &edit_manifest("\"steps\"", "\"stride\": 2, \"steps\""),
            ),
            vec!["manifest.json", "stride"],
        ),
        (
            variant("rays", &edit_manifest("\"dt\": 0.1", "\"dt\": 0.2")),
            vec!["manifest.json", "another configuration"],
        ),
        (
            variant("truncated", &|d: &Path| {
                let p = d.join("episodes/0001.safetensors");
                let b = fs::read(&p).unwrap();
                fs::write(&p, &b[..b.len() / 3]).unwrap();
            }),
            vec!["0001.safetensors"],
        ),
        (
            variant("gone", &|d: &Path| {
                fs::remove_file(d.join("episodes/0002.safetensors")).unwrap()
            }),
            vec!["0002.safetensors"],
        ),
        (
            variant("nomanifest", &|d: &Path| {
                fs::remove_file(d.join("manifest.json")).unwrap()
            }),
            vec!["manifest.json"],
        ),
        (
            variant("emptymanifest", &|d: &Path| {
                fs::write(d.join("manifest.json"), "").unwrap()
            }),
            vec!["manifest.json"],
        ),
    ];
    for (d, needles) in &cases {
        let mut needles = needles.clone();
        let name = d.file_name().unwrap().to_str().unwrap().to_string();
        needles.push(&name);
        refused(
            &[
                "train",
                "--data",
                d.to_str().unwrap(),
                "--model",
                "dcbf",
                "--out",
                o,
                "--epochs",
                "1",
                "--seq",
                "5",
            ],
            &needles,
            &out,
        );
    }
}

#[test]
fn no_command_writes_into_a_folder_that_holds_data_without_force() {
    let dir = temp_dir("busy");
    let busy = dir.join("busy");
    fs::create_dir_all(&busy).unwrap();
    fs::write(busy.join("mine.txt"), "keep").unwrap();
    let b = busy.to_str().unwrap();
    let scen = dir.join("s.json");
    fs::write(&scen, GOOD_SCENARIO).unwrap();
    let s = scen.to_str().unwrap();
    refused(
        &[
            "simulate",
            "--scenarios",
            s,
            "--controller",
            "nmpc",
            "--out",
            b,
        ],
        &["--force", "busy"],
        &busy,
    );
    refused(
        &["generate", "--count", "1", "--periods", "5", "--out", b],
        &["--force", "busy"],
        &busy,
    );
    refused(
        &[
            "eval",
            "--models",
            "../www/models",
            "--count",
            "1",
            "--out",
            b,
        ],
        &["--force", "busy"],
        &busy,
    );
    refused(
        &["reproduce", "--quick", "--out", b],
        &["--force", "busy"],
        &busy,
    );
    // A scenario file that exists is not overwritten either.
    refused(
        &["scenarios", "--count", "2", "--out", s],
        &["--force"],
        &scen,
    );
}
