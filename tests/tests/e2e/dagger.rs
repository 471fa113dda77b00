//! `trainer dagger` end to end on a tiny dataset: a round adds the expert's labels of the states
//! the model visited, keeps the base's validation episode last, retrains, records the round next
//! to the expert; a rerun resumes; the same seed gives the same model; bad flags are refused.

use super::common::{dataset, temp_dir, train_args, trainer};
use dcbf_trainer::dataset::load;
use std::fs;

#[test]
fn a_dagger_round_labels_aggregates_retrains_and_resumes() {
    let root = temp_dir("dagger");
    let data = dataset("dagger");
    let model = root.join("model");
    let (d, m) = (data.to_str().unwrap(), model.to_str().unwrap());
    trainer(&train_args(d, "dcbf", m, "1")).unwrap();
    let run_with = |out: &str, extra: &[&str]| {
        let mut a = vec![
            "dagger",
            "--data",
            d,
            "--init",
            m,
            "--out",
            out,
            "--rounds",
            "1",
            "--count",
            "2",
            "--label-every",
            "12",
            "--epochs",
            "1",
            "--batch",
            "4",
            "--seq",
            "5",
            "--validation",
            "2",
            "--seed",
            "5",
        ];
        a.extend_from_slice(extra);
        trainer(&a)
    };
    let run = |out: &str| run_with(out, &[]);
    let a = root.join("a");
    let report = run(a.to_str().unwrap()).unwrap();
    assert!(report.contains("| 1 |"), "{report}");
    let h: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(a.join("history.json")).unwrap()).unwrap();
    let rounds = h["rounds"].as_array().unwrap();
    assert_eq!(rounds.len(), 2);
    let labelled = rounds[1]["labelled"].as_u64().unwrap() as usize;
    assert!(labelled >= 1, "{h}");
    assert_eq!(
        rounds[1]["episodes"].as_u64().unwrap() as usize,
        4 + labelled
    );
    assert_eq!(
        rounds[0]["nmpc_conser"], rounds[1]["nmpc_conser"],
        "one evaluation set"
    );
    // Per family: the model's Conser. and the expert's on the same starts.
    let fam = rounds[1]["families"].as_array().unwrap();
    assert!(
        !fam.is_empty() && fam.iter().all(|f| f[0].is_string() && f[1][0].is_f64()),
        "{h}"
    );
    // Each round: how far the model's path is from the expert's, its relaxed QPs, and (after
    // training) its validation loss; all of it drawn next to the expert's Conser.
    for r in rounds {
        let d = r["deviation"].as_f64().unwrap();
        assert!(d.is_finite() && d >= 0.0, "{h}");
        assert!(r["relaxed"].as_u64().unwrap() <= 2, "{h}");
    }
    assert!(rounds[0].get("val_loss").is_none(), "{h}");
    assert!(rounds[1]["val_loss"].as_f64().unwrap() > 0.0, "{h}");
    let svg = fs::read_to_string(a.join("dagger.svg")).unwrap();
    assert!(
        svg.contains("NMPC expert") && svg.contains("distance from the expert"),
        "{svg}"
    );
    assert!(fs::metadata(a.join("dagger.png")).unwrap().len() > 1000);
    // The aggregate: the base's training episodes, the labels, the base's validation episode last.
    let base = load(&data).unwrap();
    let agg = load(&a.join("round-1/data")).unwrap();
    assert_eq!(agg.episodes.len(), 4 + labelled);
    let (bf, af) = (&base.manifest.files, &agg.manifest.files);
    assert_eq!(af.last().unwrap().sha256, bf.last().unwrap().sha256);
    assert_eq!(af[0].sha256, bf[0].sha256);
    assert!(af[3..3 + labelled]
        .iter()
        .all(|f| f.family.as_deref() == Some("dagger-1")));
    assert!(af.iter().all(|f| f.min_b >= -1e-3));
    // Resumed, not redone; the same seed in another folder gives the same model.
    assert!(run(a.to_str().unwrap())
        .unwrap()
        .contains("round 1: done earlier, kept"));
    let b = root.join("b");
    run(b.to_str().unwrap()).unwrap();
    assert_eq!(
        fs::read(a.join("round-1/model/model.safetensors")).unwrap(),
        fs::read(b.join("round-1/model/model.safetensors")).unwrap()
    );
    for (flag, value) in [
        ("--rounds", "0"),
        ("--noise", "2"),
        ("--label-every", "0"),
        ("--lr-gains", "0"),
    ] {
        let c = root.join("c");
        let e = trainer(&[
            "dagger",
            "--data",
            d,
            "--init",
            m,
            "--out",
            c.to_str().unwrap(),
            flag,
            value,
        ])
        .unwrap_err()
        .to_string();
        assert!(e.contains(&flag[2..]), "{flag}: {e}");
    }
    // With the feasibility rows: the guarantee's QP in the roll-outs, the evaluation and the
    // retraining. The same init model evaluates differently, every evaluated episode keeps
    // b ≥ −1e-3, and a folder of a run without them is not resumed with them.
    let with = |out: &str| run_with(out, &["--feasibility", "on"]);
    let f = root.join("f");
    with(f.to_str().unwrap()).unwrap();
    let hf: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(f.join("history.json")).unwrap()).unwrap();
    assert!(
        hf["settings"].as_str().unwrap().ends_with("feasibility on"),
        "{hf}"
    );
    let rf = hf["rounds"].as_array().unwrap();
    assert_ne!(rf[0]["conser"], rounds[0]["conser"], "{hf}");
    assert!(
        rf.iter().all(|r| r["safety"].as_f64().unwrap() >= -1e-3),
        "{hf}"
    );
    let e = with(a.to_str().unwrap()).unwrap_err().to_string();
    assert!(e.contains("other settings"), "{e}");
}
