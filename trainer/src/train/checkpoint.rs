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
