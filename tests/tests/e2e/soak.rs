//! `trainer soak` and `trainer audit` as CI and a user run them, in-process: the quick stress
//! suite passes in both barrier modes and writes its figures; a breach of the guarantee makes
//! both commands fail (the binary then exits 1) after writing the report, `--allow-violations`
//! only reports it, and `--out` refuses a folder that holds data unless `--force`.

use clap::Parser;
use dcbf_trainer::{run, Cli};
use serde_json::Value;
use std::fs;
use std::path::Path;

/// A fresh path under the temporary folder (not created).
fn temp_path(name: &str) -> super::common::ScratchDir {
    super::common::temp_dir(&format!("soak-{name}"))
}

/// Runs `trainer ARGS`: the result and what it printed (printed before any error).
fn trainer(args: &[&str]) -> (anyhow::Result<()>, String) {
    let cli = Cli::try_parse_from(["trainer"].iter().chain(args)).expect("valid flags");
    let mut out = Vec::new();
    let r = run(&cli, &mut out);
    (r, String::from_utf8(out).unwrap())
}

fn json(path: &Path) -> Value {
    let text = fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no number {key} in {v}"))
}

/// The failing error as one line, with every needle.
fn one_line_error(r: anyhow::Result<()>, needles: &[&str]) -> String {
    let e = format!("{:#}", r.expect_err("the command should fail"));
    assert_eq!(e.lines().count(), 1, "one line: {e}");
    for n in needles {
        assert!(e.contains(n), "the message lacks `{n}`: {e}");
    }
    e
}

fn quick_soak_passes(barrier: &str) {
    let dir = temp_path(&format!("quick-{barrier}"));
    let d = dir.to_str().unwrap();
    let (r, md) = trainer(&["soak", "--quick", "--barrier", barrier, "--out", d]);
    if let Err(e) = r {
        panic!("soak --quick --barrier {barrier} failed: {e:#}\n{md}");
    }
    assert_eq!(fs::read_to_string(dir.join("soak.md")).unwrap(), md);
    let j = json(&dir.join("soak.json"));
    assert_eq!(j["settings"]["barrier"], barrier);
    assert_eq!(j["settings"]["feasibility"], "on");
    assert_eq!(j["passed"], true, "{md}");
    assert_eq!(j["failed_cells"].as_array().unwrap().len(), 0);
    assert_eq!(j["violations"].as_array().unwrap().len(), 0, "{md}");
    let cells = j["cells"].as_array().unwrap();
    assert_eq!(cells.len(), 112, "4 families x 7 references x 2 x 2");
    assert!(cells.iter().all(|c| num(c, "episodes") == 2.0));
    let t = &j["totals"];
    assert!(num(t, "episodes") >= 224.0, "{t}");
    assert!(num(t, "min_b") >= -1e-3, "{t}");
    assert!(num(t, "min_b_items") >= -1e-3, "{t}");
    for zero in [
        "samples_below",
        "relaxed_episodes",
        "relaxed_samples",
        "relaxed_steps",
        "bound_violations",
    ] {
        assert_eq!(num(t, zero), 0.0, "{zero}: {md}");
    }
    // Trial states of rejected adaptive steps may relax: counted and shown, not breaches.
    assert!(t.get("relaxed_evals").is_some(), "{t}");
    assert!(num(t, "max_bound_violation") <= 1e-9, "{t}");
    if barrier == "footprint" {
        assert_eq!(num(t, "contacts"), 0.0, "{md}");
    }
    // Every family drew its 28 starts inside the start set, with its rejections counted.
    let rejections = j["rejections"].as_array().unwrap();
    let families: Vec<&str> = rejections
        .iter()
        .map(|r| r["family"].as_str().unwrap())
        .collect();
    assert_eq!(families, ["behind", "beside", "ahead", "boundary"]);
    for r in rejections {
        assert_eq!(num(r, "starts"), 28.0, "{r}");
        assert!(
            num(r, "rejected") >= 0.0 && num(r, "rejection_rate") < 1.0,
            "{r}"
        );
    }
    assert!(num(&rejections[3], "bisection_steps") >= 28.0 * 18.0);
    let all = md
        .lines()
        .find(|l| l.starts_with("| **all**"))
        .expect("a totals row");
    assert!(all.contains("**224**"), "{all}");
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn the_quick_soak_passes_in_disk_mode() {
    quick_soak_passes("disk");
}

#[test]
fn the_quick_soak_passes_in_footprint_mode() {
    quick_soak_passes("footprint");
}

/// One cell that the paper's QP (no feasibility rows) is known to relax on: a start beside the
/// vehicle with the steering saturated to the left, SAFE_FIXED, seed 0, episode 0.
const RELAXING_CELL: [&str; 10] = [
    "--families",
    "beside",
    "--references",
    "saturate-left",
    "--vehicles",
    "1",
    "--integrators",
    "abm",
    "--count",
    "1",
];

#[test]
fn a_relaxed_qp_fails_the_soak_after_writing_it_and_allow_violations_only_reports_it() {
    let dir = temp_path("relaxed");
    let d = dir.to_str().unwrap();
    let mut args = vec!["soak", "--feasibility", "off"];
    args.extend(RELAXING_CELL);
    args.extend(["--out", d]);
    let (r, md) = trainer(&args);
    one_line_error(r, &["beside/saturate-left/1 vehicle/abm x20", "relaxed"]);
    assert!(md.contains("FAILED"), "{md}");
    let j = json(&dir.join("soak.json"));
    assert_eq!(j["passed"], false);
    assert_eq!(j["settings"]["feasibility"], "off");
    assert!(num(&j["totals"], "relaxed_samples") > 0.0, "{md}");
    let v = j["violations"].as_array().unwrap();
    assert_eq!(v.len(), 1, "{md}");
    assert_eq!(v[0]["episode"], 0);
    assert_eq!(v[0]["cell"], "beside/saturate-left/1 vehicle/abm x20");
    assert!(v[0]["scenario"]["ego"]["px"].is_number(), "{}", v[0]);
    assert_eq!(fs::read_to_string(dir.join("soak.md")).unwrap(), md);

    // The same seed gives the same table; --allow-violations reports the same and succeeds.
    let allowed = temp_path("relaxed-allowed");
    let a = allowed.to_str().unwrap();
    let mut args = vec!["soak", "--feasibility", "off", "--allow-violations"];
    args.extend(RELAXING_CELL);
    args.extend(["--out", a]);
    let (r, md2) = trainer(&args);
    r.unwrap();
    assert_eq!(
        md2.replace(" (--allow-violations: reported only)", ""),
        md,
        "the same seed gives the same table"
    );
    let j2 = json(&allowed.join("soak.json"));
    assert_eq!(j2["passed"], false);
    assert_eq!(j2["cells"], j["cells"]);
    assert_eq!(j2["violations"][0]["seed"], j["violations"][0]["seed"]);

    // With the feasibility rows the same cell stays feasible.
    let mut args = vec!["soak"];
    args.extend(RELAXING_CELL);
    let (r, md3) = trainer(&args);
    if let Err(e) = r {
        panic!("with the feasibility rows: {e:#}\n{md3}");
    }
    assert!(md3.contains("Passed"), "{md3}");
    let _ = fs::remove_dir_all(&dir);
    let _ = fs::remove_dir_all(&allowed);
}

#[test]
fn soak_and_audit_refuse_a_folder_that_holds_data_unless_forced() {
    for (command, file) in [("soak", "soak.json"), ("audit", "audit.json")] {
        let dir = temp_path(&format!("busy-{command}"));
        fs::create_dir_all(&dir).unwrap();
        fs::write(dir.join("keep.txt"), "data").unwrap();
        let d = dir.to_str().unwrap();
        let mut args = vec![command, "--out", d];
        if command == "soak" {
            args.extend(RELAXING_CELL);
        } else {
            args.extend(["--count", "1"]);
        }
        let (r, md) = trainer(&args);
        one_line_error(r, &[d, "--force"]);
        assert!(md.is_empty(), "refused before running: {md}");
        assert!(!dir.join(file).exists());
        args.push("--force");
        let (r, _) = trainer(&args);
        r.unwrap();
        assert!(dir.join(file).exists());
        assert_eq!(fs::read_to_string(dir.join("keep.txt")).unwrap(), "data");
        let _ = fs::remove_dir_all(&dir);
    }
}

#[test]
fn audit_fails_on_a_breach_after_writing_it_and_passes_in_both_modes() {
    // One RK4 step per period without the feasibility rows dips below zero (the README's
    // discretisation table): a breach.
    let dir = temp_path("audit-breach");
    let d = dir.to_str().unwrap();
    let breach = [
        "audit",
        "--count",
        "3",
        "--solver",
        "rk4",
        "--substeps",
        "1",
        "--feasibility",
        "off",
    ];
    let mut args = breach.to_vec();
    args.extend(["--out", d]);
    let (r, report) = trainer(&args);
    one_line_error(r, &["audit", "below -1e-3"]);
    assert!(report.contains("FAILED"), "{report}");
    let j = json(&dir.join("audit.json"));
    assert_eq!(j["passed"], false);
    assert!(num(&j["totals"], "episodes_below") > 0.0, "{j}");
    assert!(num(&j["totals"], "min_b") < -1e-3, "{j}");
    assert!(dir.join("audit.md").exists());
    let mut args = breach.to_vec();
    args.push("--allow-violations");
    let (r, _) = trainer(&args);
    r.unwrap();
    // The plain neural ODE's violations are what it shows, not a failure.
    let (r, report) = trainer(&["audit", "--count", "3", "--no-filter"]);
    r.unwrap();
    assert!(report.contains("episodes_below_-1e-3=3"), "{report}");

    for barrier in ["disk", "footprint"] {
        let dir = temp_path(&format!("audit-{barrier}"));
        let d = dir.to_str().unwrap();
        let (r, report) = trainer(&[
            "audit",
            "--count",
            "4",
            "--seed",
            "3",
            "--barrier",
            barrier,
            "--out",
            d,
        ]);
        if let Err(e) = r {
            panic!("audit --barrier {barrier}: {e:#}\n{report}");
        }
        let j = json(&dir.join("audit.json"));
        assert_eq!(j["passed"], true, "{report}");
        assert_eq!(j["settings"]["barrier"], barrier);
        let t = &j["totals"];
        assert_eq!(num(t, "episodes"), 4.0);
        assert!(
            num(t, "min_b") >= -1e-3 && num(t, "min_b_items") >= -1e-3,
            "{t}"
        );
        for zero in [
            "episodes_below",
            "relaxed_steps",
            "bound_violations",
            "contacts",
        ] {
            assert_eq!(num(t, zero), 0.0, "{zero}: {report}");
        }
        let _ = fs::remove_dir_all(&dir);
    }
    let _ = fs::remove_dir_all(&dir);
}

#[test]
fn bad_soak_flags_are_rejected() {
    for bad in [
        &["soak", "--vehicles", "3"][..],
        &["soak", "--families", "nowhere"],
        &["soak", "--quick", "--count", "5"],
        &["soak", "--barrier", "circle"],
        &["audit", "--feasibility", "maybe"],
    ] {
        assert!(Cli::try_parse_from(bad).is_err(), "{bad:?}");
    }
    let (r, _) = trainer(&["soak", "--count", "0"]);
    one_line_error(r, &["--count"]);
}
