//! The binary itself: a one-line reason and a non-zero exit on bad input.

use std::process::Command;

fn trainer(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(args)
        .output()
        .expect("the trainer binary runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn unknown_flags_and_values_fail_with_a_reason() {
    let (code, _, err) = trainer(&["audit", "--bogus"]);
    assert_ne!(code, 0);
    assert!(err.contains("--bogus"), "{err}");
    let (code, _, err) = trainer(&["audit", "--solver", "midpoint"]);
    assert_ne!(code, 0);
    assert!(err.contains("midpoint"), "{err}");
    let (code, _, _) = trainer(&[]);
    assert_ne!(code, 0);
}

#[test]
fn out_of_range_numbers_fail_with_one_line() {
    for args in [
        &["audit", "--count", "0"][..],
        &["audit", "--theta-p-value=-1"],
        &["audit", "--rtol=-1"],
        &["audit", "--solver", "rk4", "--substeps", "0"],
    ] {
        let (code, out, err) = trainer(args);
        assert_eq!(code, 1, "{args:?}");
        assert!(out.is_empty());
        assert_eq!(err.trim().lines().count(), 1, "{args:?}: {err}");
        assert!(err.starts_with("error: "), "{err}");
    }
}

#[test]
fn help_and_a_short_audit_succeed() {
    let (code, out, _) = trainer(&["--help"]);
    assert_eq!(code, 0);
    assert!(out.contains("audit"));
    let (code, out, _) = trainer(&["audit", "--count", "3", "--periods", "20"]);
    assert_eq!(code, 0);
    assert!(out.contains("episodes=3"), "{out}");
}
