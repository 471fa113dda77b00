//! What a run writes and reads back: the best model, the checkpoint for `--resume`, `--init`.

use super::*;

pub(super) fn write_best(model: &TrainModel, out: &Path, state: &TrainState) -> anyhow::Result<()> {
    let mut config = model.export_config()?;
    let a = &state.args;
    let best = state.history.iter().find(|h| h.epoch == state.best_epoch);
    config.training = Some(serde_json::json!({
        "solver": model.solver.name(),
        "substeps": a.substeps,
        "seed": a.seed,
        "epoch": state.best_epoch,
        "epochs": a.epochs,
        "val_loss": state.best_val_loss,
        "train_loss": best.map(|h| h.train_loss),
        "batch": a.batch,
        "seq": a.seq,
        "lr": a.lr,
        "noise": a.noise,
        "theta_p": a.theta_p,
        "val_episodes": a.val_episodes,
        "loss_scale": state.loss_scale,
        "data_manifest_sha256": state.data_manifest_sha256,
        "init": a.init,
    }));
    if let (Some(lr), Some(t)) = (a.lr_gains, config.training.as_mut()) {
        t["lr_gains"] = serde_json::json!(lr);
    }
    crate::model::policy_net::save_model(&model.net_vars, &config, out)
}

pub(super) fn write_checkpoint(
    trainer: &Trainer,
    out: &Path,
    state: &TrainState,
) -> anyhow::Result<()> {
    let model = &trainer.model;
    let dir = out.join("checkpoint");
    write_atomic(
        &dir.join("weights.safetensors"),
        &varmap_bytes(&model.net_vars, DType::F64)?,
    )?;
    write_atomic(
        &dir.join("extras.safetensors"),
        &varmap_bytes(&model.extra_vars, DType::F64)?,
    )?;
    let entries = trainer
        .opt
        .state()
        .iter()
        .zip(&trainer.names)
        .map(|(t, name)| tensor_entry(name, t, DType::F64))
        .collect::<candle_core::Result<Vec<_>>>()?;
    write_atomic(&dir.join("optimizer.safetensors"), &serialize(&entries)?)?;
    // The state file last: it names what the tensors above belong to.
    write_atomic(
        &dir.join("state.json"),
        serde_json::to_string_pretty(state)?.as_bytes(),
    )
}

pub(super) fn read_checkpoint(trainer: &mut Trainer, out: &Path) -> anyhow::Result<()> {
    let dir = out.join("checkpoint");
    let model = &trainer.model;
    for (file, map) in [
        ("weights.safetensors", &model.net_vars),
        ("extras.safetensors", &model.extra_vars),
    ] {
        let p = dir.join(file);
        let t = candle_core::safetensors::load_buffer(&read(&p)?, &Device::Cpu)
            .with_context(|| format!("{}: not a safetensors file", p.display()))?;
        load_into(map, &t, &p.display().to_string())?;
    }
    let p = dir.join("optimizer.safetensors");
    let t = candle_core::safetensors::load_buffer(&read(&p)?, &Device::Cpu)
        .with_context(|| format!("{}: not a safetensors file", p.display()))?;
    let state = trainer
        .names
        .iter()
        .map(|n| {
            t.get(n)
                .cloned()
                .with_context(|| format!("{}: no state for `{n}`", p.display()))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    trainer
        .opt
        .set_state(state)
        .with_context(|| format!("{}", p.display()))?;
    Ok(())
}

/// Carries the optimiser's running averages of `g²` from an `--init` model's training
/// (`DIR/checkpoint/optimizer.safetensors`, which `train` writes beside every model) for the
/// variables it holds with the same shape; the others start from zero. Returns how many were
/// carried (0 without a checkpoint: a model exported alone).
///
/// Why: RMSprop's first step from a zero average moves every parameter by `lr / √(1 − α)`
/// (10× the learning rate) in the sign of its gradient, whatever the gradient's size. From
/// scratch that is harmless; to a trained model it is a jolt that one DAgger round measured
/// taking the training loss from 0.01 to 4.3 in one step, and it never recovered.
pub(super) fn carry_init_optimizer(trainer: &mut Trainer, dir: &Path) -> anyhow::Result<usize> {
    let p = dir.join("checkpoint").join("optimizer.safetensors");
    if !p.is_file() {
        return Ok(0);
    }
    let t = candle_core::safetensors::load_buffer(&read(&p)?, &Device::Cpu)
        .with_context(|| format!("{}: not a safetensors file", p.display()))?;
    let mut carried = 0;
    let mut state = Vec::with_capacity(trainer.names.len());
    for (n, current) in trainer.names.iter().zip(trainer.opt.state()) {
        match t.get(n) {
            Some(s) if s.dims() == current.dims() => {
                let v = s.flatten_all()?.to_dtype(DType::F64)?.to_vec1::<f64>()?;
                if !v.iter().all(|x| x.is_finite() && *x >= 0.0) {
                    bail!(
                        "{}: `{n}` holds a negative or non-finite average of g²",
                        p.display()
                    );
                }
                carried += 1;
                state.push(s.clone());
            }
            _ => state.push(current.clone()),
        }
    }
    trainer
        .opt
        .set_state(state)
        .with_context(|| format!("{}", p.display()))?;
    Ok(carried)
}

/// Loads `DIR/model.json` and `DIR/model.safetensors` of an `--init` model.
pub(super) fn load_init(
    dir: &Path,
) -> anyhow::Result<(ModelConfig, std::collections::HashMap<String, Tensor>)> {
    let json = read(&dir.join("model.json"))?;
    let st = read(&dir.join("model.safetensors"))?;
    dcbf_core::policy::Policy::from_bytes(&json, &st)
        .with_context(|| format!("{}: not a model folder", dir.display()))?;
    let config = ModelConfig::from_json(&json)?;
    let tensors = candle_core::safetensors::load_buffer(&st, &Device::Cpu)?;
    Ok((config, tensors))
}

/// Copies the tensors of `from` whose names the map holds (shapes must match).
pub(super) fn load_into(
    map: &candle_nn::VarMap,
    from: &std::collections::HashMap<String, Tensor>,
    what: &str,
) -> anyhow::Result<()> {
    let data = map.data().lock().expect("VarMap mutex poisoned");
    for (name, var) in data.iter() {
        if let Some(t) = from.get(name) {
            if t.dims() != var.dims() {
                bail!(
                    "{what}: tensor {name} has shape {:?}, the model needs {:?}",
                    t.dims(),
                    var.dims()
                );
            }
            var.set(&t.to_dtype(var.dtype())?)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::step::tests::test_trainer as trainer;

    #[test]
    fn a_warm_start_carries_the_optimisers_averages_it_can() {
        let dir = std::env::temp_dir().join(format!("dcbf-carry-{}", std::process::id()));
        let mut t = trainer();
        assert_eq!(
            carry_init_optimizer(&mut t, &dir).unwrap(),
            0,
            "no checkpoint"
        );
        // A checkpoint holding every variable's average but one, and one of another shape.
        let names = t.names.clone();
        let (skip, wrong) = (&names[0], &names[1]);
        let entries: Vec<_> = names
            .iter()
            .zip(t.opt.state())
            .filter(|(n, _)| *n != skip)
            .map(|(n, s)| {
                let v = if n == wrong {
                    Tensor::ones(3, DType::F64, &Device::Cpu).unwrap()
                } else {
                    (s.ones_like().unwrap() * 0.25).unwrap()
                };
                tensor_entry(n, &v, DType::F64).unwrap()
            })
            .collect();
        write_atomic(
            &dir.join("checkpoint/optimizer.safetensors"),
            &serialize(&entries).unwrap(),
        )
        .unwrap();
        let mut t = trainer();
        assert_eq!(carry_init_optimizer(&mut t, &dir).unwrap(), names.len() - 2);
        // A corrupted average is named, not carried.
        let nan = (t.opt.state()[2].ones_like().unwrap() * f64::NAN).unwrap();
        let bad = dir.join("bad");
        write_atomic(
            &bad.join("checkpoint/optimizer.safetensors"),
            &serialize(&[tensor_entry(&names[2], &nan, DType::F64).unwrap()]).unwrap(),
        )
        .unwrap();
        let e = carry_init_optimizer(&mut trainer(), &bad)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains(names[2].as_str()) && e.contains("non-finite"),
            "{e}"
        );
        for (n, s) in names.iter().zip(t.opt.state()) {
            let v = s.flatten_all().unwrap().to_vec1::<f64>().unwrap();
            let want = if n == skip || n == wrong { 0.0 } else { 0.25 };
            assert!(v.iter().all(|&x| x == want), "{n}");
        }
        let _ = std::fs::remove_dir_all(&dir);
    }
}
