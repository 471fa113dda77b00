//! `trainer simulate` end to end: the closed-loop property through the CLI, the files it writes,
//! and what it refuses.

use clap::Parser;
use dcbf_core::prelude::CaseStudy;
use dcbf_core::sampler::StartSampler;
use dcbf_core::scenario::{scenarios_to_json, Scenario};
use dcbf_trainer::episode_csv::parse_csv;
use dcbf_trainer::{episode_path, run, Cli};
use std::fs;
use std::path::{Path, PathBuf};

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dcbf-e2e-{name}-{}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    fs::create_dir_all(&dir).unwrap();
    dir
}

/// A scenario file of `count` seeded starts of the default sampler.
fn scenario_file(dir: &Path, count: usize, seed: u64) -> PathBuf {
    let cs = CaseStudy::default();
    let scenarios: Vec<Scenario> = StartSampler::default()
        .sample_many(&cs, seed, count)
        .into_iter()
        .enumerate()
        .map(|(i, start)| Scenario::new(start, seed * 1000 + i as u64))
        .collect();
    let path = dir.join("scenarios.json");
    fs::write(&path, scenarios_to_json(&scenarios)).unwrap();
    path
}

fn simulate(args: &[&str]) -> anyhow::Result<String> {
    let cli = Cli::try_parse_from(["trainer", "simulate"].iter().chain(args)).expect("valid flags");
    let mut out = Vec::new();
    run(&cli, &mut out)?;
    Ok(String::from_utf8(out).unwrap())
}

fn summary(out: &Path) -> serde_json::Value {
    let text = fs::read_to_string(out.join("metrics.json")).unwrap();
    serde_json::from_str::<serde_json::Value>(&text).unwrap()["summary"].clone()
}

/// The minimum of `b` over every row of every CSV of a controller, recomputed from the files.
fn min_b_from_csvs(out: &Path, controller: &str, count: usize) -> f64 {
    (0..count)
        .map(|i| {
            let path = episode_path(out, controller, i);
            let text = fs::read_to_string(&path).unwrap();
            let rows = parse_csv(&text, &path.display().to_string()).unwrap();
            assert_eq!(rows.len(), 1001, "{}", path.display());
            assert_eq!(rows[0].values[0], 0.0);
            assert!((rows[1000].values[0] - 10.0).abs() < 1e-9);
            rows.iter()
                .map(|r| r.values[9])
                .fold(f64::INFINITY, f64::min)
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn dcbf_keeps_200_adversarial_scenarios_safe_and_node_collides() {
    let dir = temp_dir("adversarial");
    let scenarios = scenario_file(&dir, 200, 7);
    let s = scenarios.to_str().unwrap();
    for (solver, extra) in [("dopri5", None), ("abm", Some("10")), ("rk4", Some("10"))] {
        let out = dir.join(format!("dcbf-{solver}"));
        let mut args = vec![
            "--scenarios",
            s,
            "--controller",
            "dcbf",
            "--reference",
            "adversarial",
            "--solver",
            solver,
            "--out",
            out.to_str().unwrap(),
        ];
        if let Some(n) = extra {
            args.extend(["--substeps", n]);
        }
        simulate(&args).unwrap();
        let sum = summary(&out);
        assert_eq!(sum["episodes"], 200);
        assert_eq!(sum["collisions"], 0, "{solver}: {sum}");
        assert_eq!(sum["bound_violations"], 0, "{solver}: {sum}");
        let safety = sum["safety"].as_f64().unwrap();
        assert!(safety >= -1e-3, "{solver}: safety {safety}");
        // The table is the files: the minimum recomputed from the CSVs is the reported one.
        assert_eq!(min_b_from_csvs(&out, "dcbf", 200), safety);
    }
    let out = dir.join("node");
    simulate(&[
        "--scenarios",
        s,
        "--controller",
        "node",
        "--reference",
        "adversarial",
        "--out",
        out.to_str().unwrap(),
    ])
    .unwrap();
    let sum = summary(&out);
    assert!(sum["collisions"].as_u64().unwrap() >= 150, "node: {sum}");
    assert!(sum["safety"].as_f64().unwrap() < -1.0);
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn noisy_random_episodes_are_seeded() {
    let dir = temp_dir("seeded");
    let scenarios = scenario_file(&dir, 5, 3);
    let s = scenarios.to_str().unwrap();
    let run_once = |name: &str| {
        let out = dir.join(name);
        simulate(&[
            "--scenarios",
            s,
            "--controller",
            "dcbf",
            "--reference",
            "random",
            "--noise",
            "0.4",
            "--out",
            out.to_str().unwrap(),
        ])
        .unwrap();
        (0..5)
            .map(|i| fs::read(episode_path(&out, "dcbf", i)).unwrap())
            .collect::<Vec<_>>()
    };
    assert_eq!(run_once("a"), run_once("b"));
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn an_output_folder_with_data_is_left_alone_without_force() {
    let dir = temp_dir("force");
    let scenarios = scenario_file(&dir, 2, 1);
    let out = dir.join("out");
    fs::create_dir_all(&out).unwrap();
    fs::write(out.join("precious.txt"), "keep me").unwrap();
    let args = [
        "--scenarios",
        scenarios.to_str().unwrap(),
        "--controller",
        "dcbf",
        "--out",
        out.to_str().unwrap(),
    ];
    let err = simulate(&args).unwrap_err();
    assert!(err.to_string().contains("--force"), "{err}");
    assert_eq!(fs::read_dir(&out).unwrap().count(), 1);
    assert_eq!(
        fs::read_to_string(out.join("precious.txt")).unwrap(),
        "keep me"
    );
    let mut forced = args.to_vec();
    forced.push("--force");
    simulate(&forced).unwrap();
    assert_eq!(
        fs::read_to_string(out.join("precious.txt")).unwrap(),
        "keep me"
    );
    assert!(out.join("metrics.json").exists());
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn invalid_scenario_entries_are_rejected_before_anything_runs() {
    let dir = temp_dir("bad");
    let good = r#"{"ego": {"px": -40, "py": 0}, "obstacle": {"x": 0, "y": 0, "v": 10}}"#;
    let cases = [
        (
            format!(r#"{{"scenarios": [{good}, {{"ego": {{"px": -12, "py": 0}}}}]}}"#),
            "scenario 1: unsafe start",
        ),
        (
            format!(r#"{{"scenarios": [{good}, {{"ego": {{"py": 0}}}}]}}"#),
            "scenario 1: missing field `px`",
        ),
        (
            format!(
                r#"{{"scenarios": [{good}, {good}, {{"ego": {{"px": -40, "py": 0, "colour": 1}}}}]}}"#
            ),
            "scenario 2: unknown field `colour`",
        ),
        (
            r#"{"scenarios": [{"ego": {"px": -40, "py": 0, "v": 1e999}}]}"#.to_string(),
            "number out of range",
        ),
        (
            r#"{"scenarios": [{"ego": {"px": -40, "py": 0, "delta": 0.9}}]}"#.to_string(),
            "scenario 0: initial controls",
        ),
        (r#"{"scenarios": []}"#.to_string(), "no scenario"),
        (
            r#"{"scenarios": [], "extra": 1}"#.to_string(),
            "unknown field `extra`",
        ),
        ("not json".to_string(), "scenario file"),
        (
            format!(
                r#"{{"scenarios": [{good}, {{"ego": {{"px": -40, "py": 0}}, "extra_obstacles": [{{"y": 0}}]}}]}}"#
            ),
            "scenario 1: extra_obstacles[0].x is required",
        ),
        (
            r#"{"scenarios": [{"ego": {"px": -40, "py": 0}, "extra_obstacles": [{"x": -30}]}]}"#
                .to_string(),
            "for obstacle 1, centre",
        ),
    ];
    for (i, (text, expected)) in cases.iter().enumerate() {
        let path = dir.join(format!("bad{i}.json"));
        fs::write(&path, text).unwrap();
        let out = dir.join(format!("out{i}"));
        let err = simulate(&[
            "--scenarios",
            path.to_str().unwrap(),
            "--controller",
            "dcbf",
            "--out",
            out.to_str().unwrap(),
        ])
        .unwrap_err();
        let msg = format!("{err:#}");
        assert!(
            msg.contains(expected),
            "case {i}: '{msg}' lacks '{expected}'"
        );
        assert!(!out.exists(), "case {i}: the output folder was created");
    }
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn the_nmpc_expert_closes_the_loop_safely_and_overtakes() {
    let dir = temp_dir("nmpc");
    let scenarios = scenario_file(&dir, 10, 11);
    let out = dir.join("nmpc");
    simulate(&[
        "--scenarios",
        scenarios.to_str().unwrap(),
        "--controller",
        "nmpc",
        "--noise",
        "0.4",
        "--out",
        out.to_str().unwrap(),
    ])
    .unwrap();
    let sum = summary(&out);
    assert_eq!(sum["collisions"], 0, "{sum}");
    assert_eq!(sum["bound_violations"], 0, "{sum}");
    assert_eq!(sum["overtakes"], 10, "{sum}");
    // Safe at every 0.01 s sample, not only at the NMPC's nodes.
    assert!(sum["safety"].as_f64().unwrap() >= 0.0, "{sum}");
    assert_eq!(
        min_b_from_csvs(&out, "nmpc", 10),
        sum["safety"].as_f64().unwrap()
    );
    let _ = fs::remove_dir_all(&dir);
}

/// A model folder of the paper's shape with seeded random weights, as the trainer will write it.
fn model_dir(dir: &Path, name: &str) -> PathBuf {
    use dcbf_core::policy::{Kind, ModelConfig, Policy};
    let policy = Policy::random(ModelConfig::default_shape(Kind::Dcbf), 8).unwrap();
    let path = dir.join(name);
    fs::create_dir_all(&path).unwrap();
    fs::write(
        path.join("model.safetensors"),
        policy.to_safetensors().unwrap(),
    )
    .unwrap();
    fs::write(path.join("model.json"), policy.config().to_json()).unwrap();
    path
}

#[test]
fn a_model_folder_drives_both_controllers_and_a_bad_one_is_named() {
    let dir = temp_dir("model");
    let scenarios = scenario_file(&dir, 6, 21);
    let s = scenarios.to_str().unwrap();
    let model = model_dir(&dir, "model");
    let reference = format!("model:{}", model.display());
    for controller in ["dcbf", "node"] {
        let out = dir.join(controller);
        simulate(&[
            "--scenarios",
            s,
            "--controller",
            controller,
            "--reference",
            &reference,
            "--noise",
            "0.4",
            "--out",
            out.to_str().unwrap(),
        ])
        .unwrap();
        let sum = summary(&out);
        assert_eq!(sum["episodes"], 6);
        if controller == "dcbf" {
            assert_eq!(sum["collisions"], 0, "{sum}");
            assert!(sum["safety"].as_f64().unwrap() >= -1e-3, "{sum}");
        }
    }
    // A missing file and a damaged tensor are errors that name them; nothing is written.
    fs::remove_file(model.join("model.safetensors")).unwrap();
    let out = dir.join("missing");
    let err = format!(
        "{:#}",
        simulate(&[
            "--scenarios",
            s,
            "--controller",
            "dcbf",
            "--reference",
            &reference,
            "--out",
            out.to_str().unwrap()
        ])
        .unwrap_err()
    );
    assert!(err.contains("model.safetensors"), "{err}");
    assert!(!out.exists());
    let model = model_dir(&dir, "model");
    let mut json: serde_json::Value =
        serde_json::from_slice(&fs::read(model.join("model.json")).unwrap()).unwrap();
    json["layers"] = serde_json::json!([104, 128, 256, 64, 8, 2]);
    json["input_mean"] = serde_json::json!(vec![0.0; 104]);
    fs::write(model.join("model.json"), serde_json::to_vec(&json).unwrap()).unwrap();
    let err = format!(
        "{:#}",
        simulate(&[
            "--scenarios",
            s,
            "--controller",
            "dcbf",
            "--reference",
            &reference,
            "--out",
            out.to_str().unwrap()
        ])
        .unwrap_err()
    );
    assert!(err.contains("l3.weight"), "{err}");
    assert!(!out.exists());
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn two_obstacles_each_get_a_row_and_the_dcbf_keeps_clear_of_both() {
    let dir = temp_dir("two");
    let path = dir.join("two.json");
    fs::write(&path, r#"{"scenarios": [
        {"ego": {"px": -30, "py": 0, "v": 22}, "obstacle": {"x": 0, "y": 0, "v": 9}, "extra_obstacles": [{"x": 45, "v": 10}]},
        {"ego": {"px": -40, "py": 1, "v": 18}, "obstacle": {"x": 0, "y": 0, "v": 11}, "extra_obstacles": [{"x": 60, "y": 0, "v": 8}]}
    ]}"#).unwrap();
    for reference in ["adversarial", "random", "zero"] {
        let out = dir.join(reference);
        simulate(&[
            "--scenarios",
            path.to_str().unwrap(),
            "--controller",
            "dcbf",
            "--reference",
            reference,
            "--out",
            out.to_str().unwrap(),
        ])
        .unwrap();
        let sum = summary(&out);
        assert_eq!(sum["collisions"], 0, "{reference}: {sum}");
        assert!(
            sum["safety"].as_f64().unwrap() >= -1e-3,
            "{reference}: {sum}"
        );
    }
    let _ = fs::remove_dir_all(&dir);
}
