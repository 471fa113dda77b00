//! `trainer reproduce --quick` and `trainer eval` end to end: the whole pipeline, the table
//! recomputed from the CSVs it wrote, the plots, and bad input.

use clap::Parser;
use dcbf_trainer::episode_csv::parse_csv;
use dcbf_trainer::eval::table_from_dir;
use dcbf_trainer::Cli;
use std::fs;

use super::common::trainer;

fn temp_dir(name: &str) -> super::common::ScratchDir {
    super::common::temp_dir(&format!("eval-{name}"))
}

/// The minimum of the `b` column over every CSV of a run.
fn csv_min_b(dir: &std::path::Path, run: &str, count: usize) -> f64 {
    (0..count)
        .map(|i| {
            let p = dir.join("episodes").join(run).join(format!("{i:04}.csv"));
            let rows = parse_csv(&fs::read_to_string(&p).unwrap(), "csv").unwrap();
            assert!(rows.len() > 1);
            rows.iter()
                .map(|r| r.values[9])
                .fold(f64::INFINITY, f64::min)
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn reproduce_quick_runs_the_pipeline_and_its_table_is_the_csvs() {
    let out = temp_dir("quick");
    let www = temp_dir("quick-www");
    let report = trainer(&[
        "reproduce",
        "--quick",
        "--out",
        out.to_str().unwrap(),
        "--export",
        www.to_str().unwrap(),
    ])
    .unwrap();
    assert!(report.contains("reproduce:"), "{report}");
    let eval = out.join("eval");
    // Table I is the paper's: its disk and its QP, without the feasibility layer.
    let caption = fs::read_to_string(eval.join("table.md")).unwrap();
    assert!(
        caption.contains("the disk barrier, feasibility rows off"),
        "{caption}"
    );
    for f in [
        "summary.md",
        "data/manifest.json",
        "models/node/model.json",
        "models/dcbf/model.safetensors",
        "models/dcbf/loss.png",
        "eval/table.md",
        "eval/metrics.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    // Fig. 2b: both models' open-loop controls on the validation episode, against the expert's.
    let open: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(eval.join("open_loop.json")).unwrap()).unwrap();
    assert_eq!(open["episode"], 20, "the last of 21 episodes");
    assert_eq!(open["t"].as_array().unwrap().len(), 100);
    let runs = open["runs"].as_array().unwrap();
    assert_eq!(runs.len(), 2);
    for r in runs {
        for j in 0..2 {
            let e = r["rmse"][j].as_f64().unwrap();
            assert!(e.is_finite() && e >= 0.0, "{r}");
        }
    }
    assert!(
        report.contains("open loop, validation episode 20, dcbf: RMSE"),
        "{report}"
    );
    assert!(fs::read_to_string(out.join("summary.md"))
        .unwrap()
        .contains("eval/open_loop.png"));
    for plot in [
        "profiles",
        "trajectories",
        "snapshots",
        "min_b_histogram",
        "open_loop",
    ] {
        for ext in ["svg", "png"] {
            let p = eval.join(format!("{plot}.{ext}"));
            assert!(
                fs::metadata(&p).map(|m| m.len() > 2_000).unwrap_or(false),
                "{}",
                p.display()
            );
        }
    }
    for kind in ["dcbf", "node"] {
        assert_eq!(
            fs::read(www.join(kind).join("model.safetensors")).unwrap(),
            fs::read(out.join("models").join(kind).join("model.safetensors")).unwrap()
        );
    }

    // The table is what the CSVs say.
    let table = fs::read_to_string(eval.join("table.md")).unwrap();
    assert_eq!(table, table_from_dir(&eval).unwrap());
    let summary = fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(summary.contains(&table));
    let row = |label: &str| {
        table
            .lines()
            .find(|l| l.starts_with(&format!("| {label}")))
            .unwrap()
            .to_string()
    };
    let dcbf_min = csv_min_b(&eval, "dcbf", 10);
    let cells: Vec<String> = row("dCBF")
        .split('|')
        .map(|c| c.trim().to_string())
        .collect();
    assert_eq!(
        cells[2], "dopri5",
        "the first dCBF row is the adaptive solver's"
    );
    assert_eq!(cells[4], format!("{dcbf_min:.3}"), "Safety of the dCBF row");
    let nmpc_min = csv_min_b(&eval, "nmpc", 10);
    assert_eq!(
        row("NMPC").split('|').nth(4).unwrap().trim(),
        format!("{nmpc_min:.3}")
    );
    // A row per fixed-step integrator, as the paper ran it (fixed_adams: one 3/8-rule RK4
    // step per period), the safe mode in bold (the headline fixed-step time), RK4 x 1 kept.
    let m: serde_json::Value =
        serde_json::from_slice(&fs::read(eval.join("metrics.json")).unwrap()).unwrap();
    let solver = |name: &str| {
        m["runs"]
            .as_array()
            .unwrap()
            .iter()
            .find(|r| r["name"] == name)
            .map(|r| r["solver"].as_str().unwrap().to_string())
            .unwrap_or_else(|| panic!("no run {name}"))
    };
    assert_eq!(solver("dcbf-fixed_adams"), "Rk38 { substeps: 1 }");
    assert_eq!(solver("node-fixed_adams"), "Rk38 { substeps: 1 }");
    assert_eq!(
        solver("dcbf-safe"),
        "AdamsBashforthMoulton { substeps: 20 }"
    );
    assert_eq!(solver("dcbf-rk4x1"), "Rk4 { substeps: 1 }");
    for (label, fixed) in [
        (
            "**dCBF neural ODE (dcbf)** | **`SAFE_FIXED` (ABM, 20 steps)**",
            "dcbf-safe",
        ),
        (
            "dCBF neural ODE (dcbf) | fixed_adams × 1 (one 3/8-rule RK4 step)",
            "dcbf-fixed_adams",
        ),
        ("dCBF neural ODE (dcbf) | RK4 × 1", "dcbf-rk4x1"),
        (
            "Neural ODE (no CBF) | `SAFE_FIXED` (ABM, 20 steps)",
            "node-safe",
        ),
    ] {
        let line = table
            .lines()
            .find(|l| l.starts_with(&format!("| {label} |")))
            .unwrap_or_else(|| panic!("no row {label}\n{table}"));
        let min = csv_min_b(&eval, fixed, 10);
        assert!(line.contains(&format!("{min:.3}")), "{line} vs {min}");
    }

    // The guarantee holds for the dCBF model however little it was trained, with the adaptive
    // solver and the safe fixed-step mode.
    assert!(dcbf_min >= -1e-3, "dCBF min b {dcbf_min}");
    assert!(csv_min_b(&eval, "dcbf-safe", 10) >= -1e-3);
    assert!(nmpc_min >= 0.0);
    // (A barely trained policy may still touch the car with a corner while `b ≥ 0`: the disk
    // covers the ego's centre, not its footprint — see the soak in the README.)

    // Changing a CSV changes the recomputed table: the table is not a copy of metrics.json.
    let p = eval.join("episodes/dcbf/0003.csv");
    let text = fs::read_to_string(&p).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut f: Vec<String> = lines[5].split(',').map(str::to_string).collect();
    f[9] = "-7.5".into();
    lines[5] = f.join(",");
    fs::write(&p, lines.join("\n") + "\n").unwrap();
    assert!(table_from_dir(&eval).unwrap().contains("| -7.500 |"));
}

#[test]
fn eval_and_reproduce_refuse_bad_input() {
    let out = temp_dir("bad");
    let o = out.to_str().unwrap();
    let missing = temp_dir("no-models");
    let e = format!(
        "{:#}",
        trainer(&[
            "eval",
            "--models",
            missing.to_str().unwrap(),
            "--count",
            "2",
            "--out",
            o
        ])
        .unwrap_err()
    );
    assert!(e.contains("model.json"), "{e}");
    assert!(!out.exists(), "nothing is written when a model is missing");
    let e = trainer(&[
        "eval",
        "--models",
        "www/models",
        "--count",
        "2",
        "--noise",
        "2",
        "--out",
        o,
    ])
    .unwrap_err()
    .to_string();
    assert!(e.contains("--noise"), "{e}");
    let e = trainer(&[
        "eval",
        "--models",
        "../www/models",
        "--count",
        "2",
        "--plot-scenario",
        "5",
        "--out",
        o,
    ])
    .unwrap_err()
    .to_string();
    assert!(e.contains("--plot-scenario"), "{e}");
    for (bad, says) in [
        ("rk5x1", "expected safe, fixed_adams"),
        ("rk4x0", "at least one step"),
        ("abm", "expected safe"),
    ] {
        let e = Cli::try_parse_from([
            "trainer", "eval", "--models", "m", "--out", o, "--fixed", bad,
        ])
        .unwrap_err()
        .to_string();
        assert!(e.contains(says), "{bad}: {e}");
    }
    for (list, says) in [("none,safe", "cannot be combined"), ("safe,safe", "twice")] {
        let e = trainer(&[
            "eval",
            "--models",
            "../www/models",
            "--count",
            "2",
            "--fixed",
            list,
            "--out",
            o,
        ])
        .unwrap_err()
        .to_string();
        assert!(e.contains(says), "{list}: {e}");
    }

    // --export never replaces a model it did not write, unless told.
    let www = temp_dir("busy-www");
    fs::create_dir_all(www.join("dcbf")).unwrap();
    fs::write(www.join("dcbf/model.json"), "{}").unwrap();
    let rout = temp_dir("busy-out");
    let e = trainer(&[
        "reproduce",
        "--quick",
        "--out",
        rout.to_str().unwrap(),
        "--export",
        www.to_str().unwrap(),
    ])
    .unwrap_err()
    .to_string();
    assert!(e.contains("--force"), "{e}");
    assert_eq!(
        fs::read_to_string(www.join("dcbf/model.json")).unwrap(),
        "{}"
    );
}

#[test]
fn eval_runs_what_the_flags_ask_on_the_shipped_models() {
    let out = temp_dir("solver");
    let o = out.to_str().unwrap();
    let report = trainer(&[
        "eval",
        "--models",
        "../www/models",
        "--count",
        "2",
        "--controllers",
        "dcbf",
        "--fixed",
        "none",
        "--noise",
        "0",
        "--out",
        o,
    ])
    .unwrap();
    assert!(report.contains("dCBF neural ODE"), "{report}");
    let m: serde_json::Value =
        serde_json::from_slice(&fs::read(out.join("metrics.json")).unwrap()).unwrap();
    let runs: Vec<&str> = m["runs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| r["name"].as_str().unwrap())
        .collect();
    assert_eq!(runs, ["dcbf"]);
    assert!(!out.join("episodes/dcbf-safe").exists());
    // The shipped dCBF model is safe on these starts.
    assert!(csv_min_b(&out, "dcbf", 2) >= -1e-3);
}

#[test]
fn eval_in_footprint_mode_records_it_and_reads_its_csvs_back() {
    use dcbf_trainer::episode_csv::{B_FOOTPRINT, HEADER};
    let out = temp_dir("footprint");
    let o = out.to_str().unwrap();
    let cli = Cli::try_parse_from([
        "trainer",
        "eval",
        "--models",
        "../www/models",
        "--count",
        "2",
        "--controllers",
        "node,dcbf",
        "--fixed",
        "none",
        "--noise",
        "0",
        "--barrier",
        "footprint",
        "--out",
        o,
    ])
    .unwrap();
    let dcbf_trainer::Command::Eval(args) = &cli.command else {
        unreachable!()
    };
    let (mut report, mut notes) = (Vec::new(), Vec::new());
    dcbf_trainer::eval::run_with_notes(args, &mut report, &mut notes).unwrap();
    let notes = String::from_utf8(notes).unwrap();
    // The shipped models were trained with the paper's disk.
    assert_eq!(notes.lines().count(), 1, "{notes}");
    assert!(
        notes.contains("the dCBF model in ../www/models/dcbf was trained with the disk barrier; running it with --barrier footprint"),
        "{notes}"
    );
    let m: serde_json::Value =
        serde_json::from_slice(&fs::read(out.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(
        (m["barrier"].as_str(), m["feasibility"].as_str()),
        (Some("footprint"), Some("on"))
    );
    for run in ["node", "dcbf"] {
        for i in 0..2 {
            let p = out.join("episodes").join(run).join(format!("{i:04}.csv"));
            let text = fs::read_to_string(&p).unwrap();
            assert_eq!(
                text.lines().next().unwrap(),
                format!("{HEADER},{B_FOOTPRINT}")
            );
            let rows = parse_csv(&text, "csv").unwrap();
            assert!(rows.iter().all(|r| r.b_footprint.is_some()));
        }
    }
    // The footprint keeps the dCBF's corners out, and the table reads the CSVs back.
    let dcbf_min = (0..2)
        .map(|i| {
            let p = out.join(format!("episodes/dcbf/{i:04}.csv"));
            parse_csv(&fs::read_to_string(p).unwrap(), "csv")
                .unwrap()
                .iter()
                .map(|r| r.b_footprint.unwrap())
                .fold(f64::INFINITY, f64::min)
        })
        .fold(f64::INFINITY, f64::min);
    assert!(dcbf_min >= -1e-3, "min b_footprint {dcbf_min}");
    let table = fs::read_to_string(out.join("table.md")).unwrap();
    assert_eq!(table, table_from_dir(&out).unwrap());
    assert!(
        table.contains("the footprint barrier") && table.contains("feasibility rows on"),
        "{table}"
    );
    let row = table
        .lines()
        .find(|l| l.starts_with("| dCBF"))
        .unwrap()
        .to_string();
    let cells: Vec<&str> = row.split('|').map(str::trim).collect();
    assert_eq!(cells[4], format!("{:.3}", csv_min_b(&out, "dcbf", 2)));
    let _ = fs::remove_dir_all(&out);
}
