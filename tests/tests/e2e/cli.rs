//! The command line in-process: what `trainer audit` reports is what the safety guarantee says.

use clap::Parser;
use dcbf_trainer::{run, Cli};

fn audit(args: &[&str]) -> String {
    super::common::subcommand("audit", args).expect("audit runs")
}

fn field(report: &str, name: &str) -> f64 {
    let key = format!("{name}=");
    report
        .split_whitespace()
        .find_map(|w| w.strip_prefix(&key))
        .unwrap_or_else(|| panic!("no {name} in {report}"))
        .parse()
        .unwrap()
}

#[test]
fn filter_keeps_adversarial_episodes_safe_and_no_filter_does_not() {
    let safe = audit(&["--count", "30", "--seed", "3"]);
    assert!(field(&safe, "min_b") >= -1e-3, "{safe}");
    assert_eq!(field(&safe, "episodes_below_-1e-3"), 0.0, "{safe}");
    assert!(field(&safe, "max_bound_violation") <= 1e-9, "{safe}");
    let unsafe_ = audit(&["--count", "30", "--seed", "3", "--no-filter"]);
    assert!(field(&unsafe_, "episodes_below_-1e-3") >= 15.0, "{unsafe_}");
}

/// The README's discretisation table (the paper's QP alone, adversarial reference), its pattern
/// on the first 40 of its seeded starts: dopri5 at its default tolerances, RK4 with 10 sub-steps
/// and ABM with 10 keep every episode above −1e-3 m², one RK4 step per period takes every
/// episode below it, and nothing is relaxed.
#[test]
fn the_discretisation_table_holds_on_its_first_starts() {
    let rows: [(&[&str], f64); 4] = [
        (&[], 0.0),
        (&["--solver", "rk4", "--substeps", "10"], 0.0),
        (&["--solver", "abm", "--substeps", "10"], 0.0),
        (&["--solver", "rk4", "--substeps", "1"], 40.0),
    ];
    for (extra, below) in rows {
        let mut args = vec![
            "--count",
            "40",
            "--seed",
            "0",
            "--feasibility",
            "off",
            "--allow-violations",
        ];
        args.extend_from_slice(extra);
        let report = audit(&args);
        assert_eq!(
            field(&report, "episodes_below_-1e-3"),
            below,
            "{extra:?}: {report}"
        );
        assert!(
            field(&report, "max_bound_violation") <= 1e-9,
            "{extra:?}: {report}"
        );
        assert_eq!(field(&report, "relaxed_steps"), 0.0, "{extra:?}: {report}");
    }
}

#[test]
fn fixed_step_mode_with_substeps_is_safe() {
    let report = audit(&[
        "--count",
        "30",
        "--seed",
        "4",
        "--solver",
        "rk4",
        "--substeps",
        "10",
    ]);
    assert!(field(&report, "min_b") >= -1e-3, "{report}");
}

#[test]
fn bad_flags_are_rejected() {
    assert!(Cli::try_parse_from(["trainer", "audit", "--solver", "midpoint"]).is_err());
    assert!(Cli::try_parse_from(["trainer", "audit", "--bogus"]).is_err());
    let cli =
        Cli::try_parse_from(["trainer", "audit", "--substeps", "0", "--solver", "rk4"]).unwrap();
    let err = run(&cli, &mut Vec::new()).unwrap_err();
    assert!(err.to_string().contains("substeps"), "{err}");
    let cli = Cli::try_parse_from(["trainer", "audit", "--theta-p-value=-1"]).unwrap();
    assert!(run(&cli, &mut Vec::new()).is_err());
}

/// One vocabulary: counts are `--count`, episode lengths `--periods`, a training noise range
/// `--noise-max`, a fixed ϑp `--theta-p-value`; the older names still parse, to the same
/// arguments.
#[test]
fn the_older_flag_names_parse_as_the_new_ones() {
    let debug = |args: &[&str]| format!("{:?}", Cli::try_parse_from(args).unwrap());
    for (new, old) in [
        (
            &[
                "trainer",
                "generate",
                "--out",
                "d",
                "--count",
                "3",
                "--periods",
                "4",
            ][..],
            &[
                "trainer",
                "generate",
                "--out",
                "d",
                "--episodes",
                "3",
                "--steps",
                "4",
            ][..],
        ),
        (
            &["trainer", "soak", "--count", "5"],
            &["trainer", "soak", "--per-cell", "5"],
        ),
        (
            &["trainer", "audit", "--theta-p-value", "3"],
            &["trainer", "audit", "--theta-p", "3"],
        ),
        (
            &[
                "trainer",
                "train",
                "--data",
                "d",
                "--model",
                "node",
                "--out",
                "o",
                "--noise-max",
                "0.2",
            ],
            &[
                "trainer", "train", "--data", "d", "--model", "node", "--out", "o", "--noise",
                "0.2",
            ],
        ),
    ] {
        assert_eq!(debug(new), debug(old));
    }
}

#[test]
fn completions_are_printed_for_each_shell_and_name_the_subcommands() {
    for shell in ["bash", "zsh", "fish", "powershell", "elvish"] {
        let cli = Cli::try_parse_from(["trainer", "completions", shell]).unwrap();
        let mut out = Vec::new();
        run(&cli, &mut out).unwrap();
        let text = String::from_utf8(out).unwrap();
        for word in ["simulate", "soak", "reproduce", "barrier", "theta-p-value"] {
            assert!(text.contains(word), "{shell}: no {word}");
        }
    }
    assert!(Cli::try_parse_from(["trainer", "completions", "tcsh"]).is_err());
}
