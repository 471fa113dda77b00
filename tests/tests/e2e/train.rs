//! `trainer train` end to end: a small dataset, both models, the files `dcbf-core` reads,
//! parity of candle and `dcbf-core` on the trained weights, exact resume, and bad input.

use candle_core::{DType, Device, Tensor};
use dcbf_core::policy::{ModelConfig, Policy};
use dcbf_trainer::dataset::sha256_hex;
use dcbf_trainer::model::policy_net::PolicyNet;
use std::fs;
use std::path::Path;

use super::common::{dataset, snapshot, train_args, trainer};

fn temp_dir(name: &str) -> super::common::ScratchDir {
    super::common::temp_dir(&format!("train-{name}"))
}

#[test]
fn a_trained_model_is_read_by_core_and_equals_candles_forward() {
    let data = dataset("parity");
    let mut paper = None;
    for (kind, extra) in [
        ("dcbf", vec![]),
        ("node", vec![]),
        ("dcbf", vec!["--theta-p", "param", "--solver", "dopri5"]),
        ("dcbf", vec!["--observation", "lane"]),
    ] {
        let out = temp_dir(&format!("parity-{kind}-{}", extra.len()));
        let mut args = train_args(data.to_str().unwrap(), kind, out.to_str().unwrap(), "2");
        args.extend(extra.iter().copied());
        let report = trainer(&args).unwrap();
        assert!(report.contains("epoch 2:"), "{report}");
        for f in [
            "model.json",
            "model.safetensors",
            "history.json",
            "loss.svg",
            "checkpoint/state.json",
        ] {
            assert!(out.join(f).is_file(), "{kind}: {f} missing");
        }
        let history: serde_json::Value =
            serde_json::from_slice(&fs::read(out.join("history.json")).unwrap()).unwrap();
        assert_eq!(history.as_array().unwrap().len(), 2);
        let json = fs::read(out.join("model.json")).unwrap();
        let st = fs::read(out.join("model.safetensors")).unwrap();
        let config = ModelConfig::from_json(&json).unwrap();
        let training = config.training.clone().unwrap();
        assert_eq!(
            training["data_manifest_sha256"].as_str().unwrap(),
            sha256_hex(&fs::read(data.join("manifest.json")).unwrap())
        );
        assert!(training["val_loss"].as_f64().unwrap().is_finite());
        assert!(
            config.gains.p.iter().all(|&p| p >= 2.0),
            "gains stay at or above the case study's"
        );
        let lane = extra.contains(&"lane");
        assert_eq!(
            config.observation,
            if lane {
                dcbf_core::policy::Observation::Lane
            } else {
                dcbf_core::policy::Observation::Paper
            }
        );
        assert_eq!(config.layers[0], if lane { 105 } else { 104 });
        if extra.contains(&"fixed") {
            assert_eq!(
                config.theta_p,
                dcbf_core::policy::ThetaP::Fixed { value: 2.0 }
            );
        }
        let mut policy = Policy::from_bytes(&json, &st).unwrap();
        let vb =
            candle_nn::VarBuilder::from_buffered_safetensors(st.clone(), DType::F32, &Device::Cpu)
                .unwrap();
        let net = PolicyNet::new(&config, vb).unwrap();
        let n = config.layers[0];
        let inputs: Vec<f32> = (0..8 * n)
            .map(|i| {
                let k = i % n;
                if k < n - 4 {
                    4.0 + (i as f32 * 0.37).sin().abs() * 26.0
                } else {
                    0.1 * (i as f32).cos() + if k == n - 1 { 19.0 } else { 0.0 }
                }
            })
            .collect();
        let (y, theta) = net
            .forward(&Tensor::from_vec(inputs.clone(), (8, n), &Device::Cpu).unwrap())
            .unwrap();
        let y = y.to_vec2::<f32>().unwrap();
        let mut worst = 0.0_f64;
        for (b, row) in inputs.chunks(n).enumerate() {
            let out = policy.forward(row).unwrap();
            for j in 0..2 {
                let (c, p) = (f64::from(y[b][j]), f64::from(out.y[j]));
                worst = worst.max((c - p).abs() / c.abs().max(p.abs()).max(1e-3));
            }
            if let Some(t) = &theta {
                let c = f64::from(t.to_vec2::<f32>().unwrap()[b][0]);
                worst = worst.max((c - f64::from(out.theta_p)).abs() / c.abs().max(1e-3));
            }
        }
        assert!(
            worst <= 1e-5,
            "{kind}: candle and dcbf-core differ by {worst:e}"
        );
        if kind == "dcbf" && extra.is_empty() {
            paper = Some(out);
        }
    }
    // Warm-starting from a model that reads another observation is refused by name.
    let paper = paper.expect("the paper's dCBF model was trained");
    let out = temp_dir("parity-mismatch");
    let mut args = train_args(data.to_str().unwrap(), "dcbf", out.to_str().unwrap(), "1");
    args.extend(["--init", paper.to_str().unwrap(), "--observation", "lane"]);
    let err = trainer(&args).unwrap_err().to_string();
    assert!(
        err.contains("observation paper") && err.contains("lane"),
        "{err}"
    );
    assert!(!out.join("model.json").exists());
}

#[test]
fn resume_continues_exactly_where_it_stopped() {
    let data = dataset("resume");
    let d = data.to_str().unwrap();
    let straight = temp_dir("straight");
    trainer(&train_args(d, "dcbf", straight.to_str().unwrap(), "3")).unwrap();
    let split = temp_dir("split");
    let s = split.to_str().unwrap();
    trainer(&train_args(d, "dcbf", s, "2")).unwrap();
    let mut args = train_args(d, "dcbf", s, "3");
    args.push("--resume");
    let report = trainer(&args).unwrap();
    assert!(report.contains("resuming after epoch 2"), "{report}");
    for f in [
        "checkpoint/weights.safetensors",
        "checkpoint/extras.safetensors",
        "checkpoint/optimizer.safetensors",
    ] {
        assert_eq!(
            fs::read(straight.join(f)).unwrap(),
            fs::read(split.join(f)).unwrap(),
            "{f}"
        );
    }
    let losses = |dir: &Path| -> Vec<(f64, f64)> {
        let h: serde_json::Value =
            serde_json::from_slice(&fs::read(dir.join("history.json")).unwrap()).unwrap();
        h.as_array()
            .unwrap()
            .iter()
            .map(|e| {
                (
                    e["train_loss"].as_f64().unwrap(),
                    e["val_loss"].as_f64().unwrap(),
                )
            })
            .collect()
    };
    assert_eq!(losses(&straight), losses(&split));

    // Resuming with other settings is refused, naming the checkpoint.
    let mut other = train_args(d, "dcbf", s, "4");
    other.extend(["--resume", "--seed", "9"]);
    let e = trainer(&other).unwrap_err().to_string();
    assert!(
        e.contains("state.json") && e.contains("other arguments"),
        "{e}"
    );
    // Without a checkpoint there is nothing to resume.
    let empty = temp_dir("nothing");
    let mut none = train_args(d, "node", empty.to_str().unwrap(), "2");
    none.push("--resume");
    let e = format!("{:#}", trainer(&none).unwrap_err());
    assert!(e.contains("checkpoint"), "{e}");
}

#[test]
fn bad_input_is_refused_and_nothing_is_lost() {
    let data = dataset("bad");
    let d = data.to_str().unwrap();

    // An output folder that holds data.
    let busy = temp_dir("busy");
    fs::create_dir_all(&busy).unwrap();
    fs::write(busy.join("notes.txt"), "mine").unwrap();
    let e = trainer(&train_args(d, "node", busy.to_str().unwrap(), "1"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("--force"), "{e}");
    assert_eq!(
        snapshot(&busy),
        vec![(busy.join("notes.txt"), b"mine".to_vec())]
    );

    // A dataset from another configuration (another control period).
    let other = temp_dir("other-data");
    fs::create_dir_all(other.join("episodes")).unwrap();
    for (p, bytes) in snapshot(&data) {
        let rel = p.strip_prefix(&data).unwrap();
        fs::write(other.join(rel), bytes).unwrap();
    }
    let manifest = fs::read_to_string(other.join("manifest.json")).unwrap();
    fs::write(
        other.join("manifest.json"),
        manifest.replace("\"dt\": 0.1", "\"dt\": 0.05"),
    )
    .unwrap();
    let out = temp_dir("other-out");
    let e = trainer(&train_args(
        other.to_str().unwrap(),
        "dcbf",
        out.to_str().unwrap(),
        "1",
    ))
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("manifest.json") && e.contains("another configuration"),
        "{e}"
    );

    // A non-finite loss: stop with a clear message and keep the last good epoch untouched.
    let run_dir = temp_dir("nan");
    let r = run_dir.to_str().unwrap();
    trainer(&train_args(d, "dcbf", r, "1")).unwrap();
    let before = snapshot(&run_dir);
    let mut blow_up = train_args(d, "dcbf", r, "2");
    blow_up.extend(["--resume", "--lr", "1e300"]);
    let e = trainer(&blow_up).unwrap_err().to_string();
    assert!(
        e.contains("training stopped")
            && e.contains("finite")
            && e.contains("checkpoint of epoch 1"),
        "{e}"
    );
    assert_eq!(
        snapshot(&run_dir),
        before,
        "the last good checkpoint and model are kept as they were"
    );

    // Flag values out of range.
    for (flag, value) in [
        ("--noise-max", "1.5"),
        ("--lr=-1", ""),
        ("--lr-gains", "0"),
        ("--substeps", "0"),
    ] {
        let mut a = train_args(d, "node", "/nonexistent/never", "1");
        a.push(flag);
        if !value.is_empty() {
            a.push(value);
        }
        let e = trainer(&a).unwrap_err().to_string();
        let name = flag.split('=').next().unwrap();
        assert!(e.contains(name), "{flag}: {e}");
    }
}

/// The paper's second stage: `--freeze-policy` trains the dCBF's own parameters alone, so the
/// policy network's layers come out exactly as `--init` gave them (without it they move); the
/// flag is refused for the neural ODE.
#[test]
fn freeze_policy_trains_the_dcbf_parameters_alone() {
    let data = dataset("freeze");
    let d = data.to_str().unwrap();
    let root = temp_dir("freeze-models");
    let (node, frozen, free) = (root.join("node"), root.join("frozen"), root.join("free"));
    trainer(&train_args(d, "node", node.to_str().unwrap(), "1")).unwrap();
    let stage_two = |out: &Path, freeze: bool| {
        let mut a = train_args(d, "dcbf", out.to_str().unwrap(), "2");
        a.extend(["--init", node.to_str().unwrap(), "--feasibility", "off"]);
        if freeze {
            a.push("--freeze-policy");
        }
        trainer(&a).unwrap();
    };
    stage_two(&frozen, true);
    stage_two(&free, false);
    let layers = |dir: &Path| {
        let t =
            candle_core::safetensors::load(dir.join("model.safetensors"), &Device::Cpu).unwrap();
        let mut names: Vec<&String> = t.keys().filter(|n| n.starts_with('l')).collect();
        names.sort();
        names
            .into_iter()
            .map(|n| {
                (
                    n.clone(),
                    t[n].flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                )
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(
        layers(&frozen),
        layers(&node),
        "the frozen layers are the neural ODE's"
    );
    assert_ne!(
        layers(&free),
        layers(&node),
        "trained end to end, they move"
    );
    let x = root.join("x");
    let mut a = train_args(d, "node", x.to_str().unwrap(), "1");
    a.push("--freeze-policy");
    let e = trainer(&a).unwrap_err().to_string();
    assert!(e.contains("--model dcbf"), "{e}");
    let _ = fs::remove_dir_all(&root);
}

/// `--lr-gains`: model.json records the gains' own learning rate (and only when it is given);
/// the flag is refused for the neural ODE. (That the rate reaches the gains' update is
/// `dcbf_trainer::train::step`'s test; that each variable steps at its own rate, the
/// optimiser's.)
#[test]
fn the_gains_learning_rate_is_recorded_and_needs_the_dcbf() {
    let data = dataset("lr-gains");
    let d = data.to_str().unwrap();
    let root = temp_dir("lr-gains-models");
    let run = |name: &str, lr_gains: Option<&str>| -> serde_json::Value {
        let out = root.join(name);
        let mut a = train_args(d, "dcbf", out.to_str().unwrap(), "1");
        a.extend(["--feasibility", "off"]);
        if let Some(lr) = lr_gains {
            a.extend(["--lr-gains", lr]);
        }
        trainer(&a).unwrap();
        serde_json::from_slice(&fs::read(out.join("model.json")).unwrap()).unwrap()
    };
    let (plain, fast) = (run("plain", None), run("fast", Some("0.05")));
    assert!(
        plain["training"].get("lr_gains").is_none(),
        "{}",
        plain["training"]
    );
    assert_eq!(fast["training"]["lr_gains"].as_f64(), Some(0.05));
    let x = root.join("x");
    let mut a = train_args(d, "node", x.to_str().unwrap(), "1");
    a.extend(["--lr-gains", "0.05"]);
    let e = trainer(&a).unwrap_err().to_string();
    assert!(e.contains("--model dcbf"), "{e}");
    let _ = fs::remove_dir_all(&root);
}
