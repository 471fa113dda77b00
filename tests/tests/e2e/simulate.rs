//! `trainer simulate` end to end: the closed-loop property through the CLI, the files it writes,
//! and what it refuses.

use clap::Parser;
use dcbf_core::prelude::CaseStudy;
use dcbf_core::sampler::StartSampler;
use dcbf_core::scenario::{scenarios_to_json, Scenario};
use dcbf_trainer::episode_csv::parse_csv;
use dcbf_trainer::{episode_path, Cli};
use std::fs;
use std::path::{Path, PathBuf};

fn temp_dir(name: &str) -> super::common::ScratchDir {
    super::common::fresh_dir(name)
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
    super::common::subcommand("simulate", args)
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
    let refused = || {
        format!(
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
        )
    };
    let err = refused();
    assert!(err.contains("model.safetensors"), "{err}");
    assert!(!out.exists());
    let model = model_dir(&dir, "model");
    let mut json: serde_json::Value =
        serde_json::from_slice(&fs::read(model.join("model.json")).unwrap()).unwrap();
    json["layers"] = serde_json::json!([104, 128, 256, 64, 8, 2]);
    json["input_mean"] = serde_json::json!(vec![0.0; 104]);
    fs::write(model.join("model.json"), serde_json::to_vec(&json).unwrap()).unwrap();
    let err = refused();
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

/// Parses `trainer simulate ARGS` and runs it with its notes (stderr) captured.
fn simulate_noted(args: &[&str]) -> (anyhow::Result<String>, String) {
    let cli = Cli::try_parse_from(["trainer", "simulate"].iter().chain(args)).expect("valid flags");
    let dcbf_trainer::Command::Simulate(sim) = &cli.command else {
        unreachable!()
    };
    let (mut out, mut notes) = (Vec::new(), Vec::new());
    let result = sim
        .run(&mut out, &mut notes)
        .map(|()| String::from_utf8(out).unwrap());
    (result, String::from_utf8(notes).unwrap())
}

fn metrics(out: &Path) -> serde_json::Value {
    serde_json::from_slice(&fs::read(out.join("metrics.json")).unwrap()).unwrap()
}

/// A scenario file of `count` seeded starts inside the start sets of both barrier modes.
fn both_modes_file(dir: &Path, count: usize, seed: u64) -> (PathBuf, Vec<Scenario>) {
    use dcbf_core::hocbf::BarrierMode;
    use dcbf_core::safety::Safety;
    let cs = CaseStudy::default();
    let footprint = Safety {
        barrier: BarrierMode::Footprint,
        ..Safety::default()
    };
    let scenarios: Vec<Scenario> = StartSampler::default()
        .sample_many(&cs, seed, 4 * count)
        .into_iter()
        .filter(|s| {
            cs.check_start(&footprint, &s.x, &s.u, &[s.obstacle], cs.p)
                .is_ok()
        })
        .take(count)
        .enumerate()
        .map(|(i, start)| Scenario::new(start, seed * 1000 + i as u64))
        .collect();
    assert_eq!(scenarios.len(), count);
    let path = dir.join("both.json");
    fs::write(&path, scenarios_to_json(&scenarios)).unwrap();
    (path, scenarios)
}

#[test]
fn skip_invalid_runs_the_valid_entries_and_lists_the_others() {
    let dir = temp_dir("skip");
    let path = dir.join("mixed.json");
    // 0, 2 and 4 are valid; 1 is inside the disk, 3 misses its px.
    fs::write(
        &path,
        r#"{"scenarios": [
            {"ego": {"px": -40, "py": 0}, "seed": 10},
            {"ego": {"px": -12, "py": 0}},
            {"ego": {"px": -35, "py": 1, "v": 18}, "seed": 12},
            {"ego": {"py": 0}},
            {"ego": {"px": -30, "py": -1}, "seed": 14}
        ]}"#,
    )
    .unwrap();
    let p = path.to_str().unwrap();
    let out = dir.join("skipped");
    let o = out.to_str().unwrap();
    let (report, notes) = simulate_noted(&[
        "--scenarios",
        p,
        "--controller",
        "dcbf",
        "--skip-invalid",
        "--out",
        o,
    ]);
    let report = report.unwrap();
    assert!(report.contains("3 episodes (2 skipped)"), "{report}");
    assert_eq!(notes.lines().count(), 1, "one line: {notes}");
    assert!(
        notes.contains("skipped 2 of 5 entries") && notes.contains("scenario 1: unsafe start"),
        "{notes}"
    );
    let m = metrics(&out);
    assert_eq!(m["skipped"], serde_json::json!([1, 3]));
    assert_eq!(m["summary"]["episodes"], 3);
    let episodes = m["episodes"].as_array().unwrap();
    let indices: Vec<u64> = episodes
        .iter()
        .map(|e| e["index"].as_u64().unwrap())
        .collect();
    let seeds: Vec<u64> = episodes
        .iter()
        .map(|e| e["seed"].as_u64().unwrap())
        .collect();
    assert_eq!((indices, seeds), (vec![0, 2, 4], vec![10, 12, 14]));
    // The CSVs keep the entries' indices as names.
    for i in 0..5 {
        assert_eq!(
            episode_path(&out, "dcbf", i).exists(),
            i % 2 == 0,
            "episode {i}"
        );
    }
    // The same entry run alone gives the same CSV: skipping does not renumber seeds.
    let alone = dir.join("alone.json");
    fs::write(
        &alone,
        r#"{"scenarios": [{"ego": {"px": -35, "py": 1, "v": 18}, "seed": 12}]}"#,
    )
    .unwrap();
    let out1 = dir.join("alone");
    simulate(&[
        "--scenarios",
        alone.to_str().unwrap(),
        "--controller",
        "dcbf",
        "--out",
        out1.to_str().unwrap(),
    ])
    .unwrap();
    assert_eq!(
        fs::read(episode_path(&out1, "dcbf", 0)).unwrap(),
        fs::read(episode_path(&out, "dcbf", 2)).unwrap()
    );

    // Without the flag: the first invalid entry is the error, and nothing is written.
    let out2 = dir.join("strict");
    let (err, notes) = simulate_noted(&[
        "--scenarios",
        p,
        "--controller",
        "dcbf",
        "--out",
        out2.to_str().unwrap(),
    ]);
    let err = format!("{:#}", err.unwrap_err());
    assert!(err.contains("scenario 1: unsafe start"), "{err}");
    assert!(notes.is_empty(), "{notes}");
    assert!(!out2.exists());
    // A file with no valid entry is an error even with the flag.
    let none = dir.join("none.json");
    fs::write(
        &none,
        r#"{"scenarios": [{"ego": {"px": -12, "py": 0}}, {"ego": {"py": 0}}]}"#,
    )
    .unwrap();
    let out3 = dir.join("none");
    let (err, _) = simulate_noted(&[
        "--scenarios",
        none.to_str().unwrap(),
        "--controller",
        "dcbf",
        "--skip-invalid",
        "--out",
        out3.to_str().unwrap(),
    ]);
    let err = format!("{:#}", err.unwrap_err());
    assert!(err.contains("every one of its 2 entries"), "{err}");
    assert!(!out3.exists());
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn the_footprint_mode_checks_its_start_set_and_writes_the_corners_minimum() {
    use dcbf_core::barrier::Barrier;
    use dcbf_core::hocbf::BarrierMode;
    use dcbf_trainer::episode_csv::{B_FOOTPRINT, HEADER};
    let dir = temp_dir("footprint");
    let cs = CaseStudy::default();
    let (path, scenarios) = both_modes_file(&dir, 4, 5);
    let s = path.to_str().unwrap();
    let run_mode = |mode: &str| {
        let out = dir.join(mode);
        simulate(&[
            "--scenarios",
            s,
            "--controller",
            "dcbf",
            "--reference",
            "adversarial",
            "--barrier",
            mode,
            "--out",
            out.to_str().unwrap(),
        ])
        .unwrap();
        out
    };
    let out = run_mode("footprint");
    let m = metrics(&out);
    assert_eq!(
        (m["barrier"].as_str(), m["feasibility"].as_str()),
        (Some("footprint"), Some("on"))
    );
    // The footprint keeps the car's body off the vehicle, not only its centre.
    assert_eq!(m["summary"]["collisions"], 0, "{}", m["summary"]);
    for (i, scenario) in scenarios.iter().enumerate() {
        let p = episode_path(&out, "dcbf", i);
        let text = fs::read_to_string(&p).unwrap();
        assert_eq!(
            text.lines().next().unwrap(),
            format!("{HEADER},{B_FOOTPRINT}")
        );
        let rows = parse_csv(&text, "csv").unwrap();
        assert_eq!(rows.len(), 1001);
        let obstacles = scenario.obstacles();
        let corners = BarrierMode::Footprint.items(&cs, &obstacles);
        assert_eq!(corners.len(), 4);
        let mut min = f64::INFINITY;
        for r in &rows {
            let v = r.values;
            let x = [v[1], v[2], v[3], v[4]];
            let want = corners
                .iter()
                .map(|c| c.b(&x, v[0]))
                .fold(f64::INFINITY, f64::min);
            assert_eq!(r.b_footprint, Some(want), "t = {}", v[0]);
            // `b` stays the paper's disk value.
            assert_eq!(v[9], cs.disk(obstacles[0]).b(&x, &v[0]), "t = {}", v[0]);
            min = min.min(want);
        }
        assert!(min >= -1e-3, "episode {i}: min b_footprint {min}");
        let reported = m["episodes"][i]["min_b_items"].as_f64().unwrap();
        assert_eq!(reported, min, "episode {i}");
    }
    // The same file in disk mode: the paper's ten columns.
    let disk = run_mode("disk");
    let text = fs::read_to_string(episode_path(&disk, "dcbf", 0)).unwrap();
    assert_eq!(text.lines().next().unwrap(), HEADER);
    assert_eq!(metrics(&disk)["barrier"], "disk");

    // A start that meets the disk's chain but puts a corner inside the footprint's disk is
    // outside the footprint's start set: an error naming the entry, or skipped.
    let near = dir.join("near.json");
    // Centre 15.6 m from the disk's centre (b > 0), the front corners inside 15.70 m.
    fs::write(
        &near,
        r#"{"scenarios": [{"ego": {"px": -40, "py": 0}}, {"ego": {"px": -15.6, "py": -12, "v": 10}, "obstacle": {"x": 0, "y": 0, "v": 10}}]}"#,
    )
    .unwrap();
    let o = dir.join("near-out");
    let (err, _) = simulate_noted(&[
        "--scenarios",
        near.to_str().unwrap(),
        "--controller",
        "dcbf",
        "--barrier",
        "footprint",
        "--out",
        o.to_str().unwrap(),
    ]);
    let err = format!("{:#}", err.unwrap_err());
    assert!(err.contains("scenario 1: unsafe start"), "{err}");
    assert!(err.contains("corner"), "{err}");
    assert!(!o.exists());
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn the_saturating_references_parse_and_steer_to_their_side() {
    use dcbf_trainer::ReferenceArg;
    for (text, arg) in [
        ("saturate-left", ReferenceArg::Named("saturate-left")),
        ("saturate-right", ReferenceArg::Named("saturate-right")),
    ] {
        let parsed: ReferenceArg = text.parse().unwrap();
        assert_eq!(parsed, arg);
        assert_eq!(parsed.to_string(), text);
    }
    let e = "saturate-up".parse::<ReferenceArg>().unwrap_err();
    assert!(e.contains("saturate-left"), "{e}");
    let dir = temp_dir("saturate");
    let path = dir.join("far.json");
    // Far behind the vehicle: nothing near the disk for the first second.
    fs::write(
        &path,
        r#"{"scenarios": [{"ego": {"px": -45, "py": 0, "v": 15}}, {"ego": {"px": -40, "py": 1, "v": 16}}]}"#,
    )
    .unwrap();
    let s = path.to_str().unwrap();
    let mut delta_half_s = Vec::new();
    for reference in ["saturate-left", "saturate-right"] {
        let out = dir.join(reference);
        simulate(&[
            "--scenarios",
            s,
            "--controller",
            "dcbf",
            "--reference",
            reference,
            "--out",
            out.to_str().unwrap(),
        ])
        .unwrap();
        let m = metrics(&out);
        assert_eq!(m["reference"], reference);
        assert_eq!(m["summary"]["bound_violations"], 0, "{}", m["summary"]);
        assert!(m["summary"]["safety"].as_f64().unwrap() >= -1e-3);
        for i in 0..2 {
            let text = fs::read_to_string(episode_path(&out, "dcbf", i)).unwrap();
            let rows = parse_csv(&text, "csv").unwrap();
            // 0.5 s in, far from the disk: steering hard to the reference's side (as fast as
            // the filter lets it) and at full throttle.
            delta_half_s.push(rows[50].values[5]);
            assert!(
                rows[50].values[4] > rows[0].values[4] + 0.3,
                "{reference}: no throttle"
            );
        }
    }
    assert!(
        delta_half_s[..2].iter().all(|d| *d > 0.1),
        "left: {delta_half_s:?}"
    );
    assert!(
        delta_half_s[2..].iter().all(|d| *d < -0.1),
        "right: {delta_half_s:?}"
    );
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn a_model_of_the_other_barrier_mode_runs_and_is_noted() {
    use dcbf_core::policy::{Kind, ModelConfig, Policy};
    let dir = temp_dir("model-mode");
    let (scenarios, _) = both_modes_file(&dir, 2, 23);
    let s = scenarios.to_str().unwrap();
    let mut config = ModelConfig::default_shape(Kind::Dcbf);
    config.barrier = Some("footprint".into());
    let policy = Policy::random(config, 8).unwrap();
    let model = dir.join("model");
    fs::create_dir_all(&model).unwrap();
    fs::write(
        model.join("model.safetensors"),
        policy.to_safetensors().unwrap(),
    )
    .unwrap();
    fs::write(model.join("model.json"), policy.config().to_json()).unwrap();
    let reference = format!("model:{}", model.display());
    let run_with = |controller: &str, barrier: &str| {
        let out = dir.join(format!("{controller}-{barrier}"));
        let (r, notes) = simulate_noted(&[
            "--scenarios",
            s,
            "--controller",
            controller,
            "--reference",
            &reference,
            "--barrier",
            barrier,
            "--out",
            out.to_str().unwrap(),
        ]);
        r.unwrap();
        assert_eq!(metrics(&out)["summary"]["episodes"], 2);
        notes
    };
    let notes = run_with("dcbf", "disk");
    assert_eq!(notes.lines().count(), 1, "{notes}");
    assert!(
        notes.contains("trained with the footprint barrier")
            && notes.contains("--barrier disk")
            && notes.contains(&model.display().to_string()),
        "{notes}"
    );
    assert_eq!(run_with("dcbf", "footprint"), "");
    // The neural ODE has no rows: nothing to say.
    assert_eq!(run_with("node", "disk"), "");
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn a_start_familys_scenario_file_is_its_box_and_runs() {
    let dir = temp_dir("family");
    let f = dir.join("beside.json");
    let fs_ = f.to_str().unwrap();
    super::common::subcommand(
        "scenarios",
        &[
            "--family", "beside", "--count", "3", "--seed", "7", "--out", fs_,
        ],
    )
    .unwrap();
    let v: serde_json::Value = serde_json::from_str(&fs::read_to_string(&f).unwrap()).unwrap();
    let list = v["scenarios"].as_array().unwrap();
    assert_eq!(list.len(), 3);
    for s in list {
        let py = s["ego"]["py"].as_f64().unwrap();
        assert!((3.8..=6.5).contains(&py), "beside the vehicle: {s}");
    }
    let out = dir.join("sim");
    simulate(&[
        "--scenarios",
        fs_,
        "--controller",
        "nmpc",
        "--out",
        out.to_str().unwrap(),
    ])
    .unwrap();
    assert_eq!(summary(&out)["episodes"].as_u64(), Some(3));
}
