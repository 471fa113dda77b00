//! The command line in-process: what `trainer audit` reports is what the safety guarantee says.

use clap::Parser;
use dcbf_trainer::{run, Cli};

fn audit(args: &[&str]) -> String {
    let cli = Cli::try_parse_from(["trainer", "audit"].iter().chain(args)).expect("valid flags");
    let mut out = Vec::new();
    run(&cli, &mut out).expect("audit runs");
    String::from_utf8(out).unwrap()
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
    let cli = Cli::try_parse_from(["trainer", "audit", "--theta-p=-1"]).unwrap();
    assert!(run(&cli, &mut Vec::new()).is_err());
}
