//! The policy πθ as a candle-nn MLP, laid out exactly as `dcbf_core::policy` reads it.
//!
//! Layer `i` is `candle_nn::linear(layers[i], layers[i + 1], vb.pp("l{i}"))`, so its tensors are
//! `l{i}.weight` (out, in) and `l{i}.bias` (out). Hidden layers are followed by the configured
//! activation, the last layer by none. In ϑp head mode a `linear(hidden_last, 1,
//! vb.pp("theta_head"))` reads the *activated* last hidden layer and
//! `ϑp = min + softplus(head · h_last + bias)`. The input is normalised as `(x − mean) / std`
//! and the output is `y = output_scale ⊙ last layer`, with mean, std and scale taken from the
//! [`ModelConfig`] as constants (not trainable).

use std::path::Path;

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{Linear, Module, VarBuilder, VarMap};
use dcbf_core::policy::{Activation, ModelConfig, ThetaP, OUTPUT_DIM};
use dcbf_core::rng::SplitMix64;

use super::net_op::NetTape;

/// The policy network: an MLP with an optional ϑp head.
#[derive(Debug, Clone)]
pub struct PolicyNet {
    layers: Vec<Linear>,
    theta_head: Option<(Linear, f64)>,
    activation: Activation,
    /// Inputs after the LiDAR block (the observation's state inputs).
    rest_dim: usize,
    /// `[1, in]`, in the weights' dtype.
    mean: Tensor,
    /// `[1, in]`, in the weights' dtype.
    std: Tensor,
    /// `[1, 2]`, in the weights' dtype.
    scale: Tensor,
    dtype: DType,
}

impl PolicyNet {
    /// Builds (or fetches, depending on `vb`) the network of `config`.
    ///
    /// The config is validated first; an invalid one is reported as a candle error carrying
    /// the `dcbf_core` message. The weights' dtype is `vb.dtype()`.
    pub fn new(config: &ModelConfig, vb: VarBuilder) -> Result<Self> {
        config
            .validate()
            .map_err(|e| candle_core::Error::Msg(format!("invalid model config: {e}")))?;
        let rest_dim = config.observation.state_dim();
        if config.layers[0] <= rest_dim {
            candle_core::bail!(
                "invalid model config: {} inputs leave no LiDAR block before the {rest_dim} state inputs of observation {}",
                config.layers[0],
                config.observation.name()
            );
        }
        let dtype = vb.dtype();
        let device = vb.device().clone();
        let mut layers = Vec::with_capacity(config.layers.len() - 1);
        for (i, pair) in config.layers.windows(2).enumerate() {
            layers.push(candle_nn::linear(pair[0], pair[1], vb.pp(format!("l{i}")))?);
        }
        let theta_head = match config.theta_p {
            ThetaP::Head { min } => {
                let hidden_last = config.layers[config.layers.len() - 2];
                let head = candle_nn::linear(hidden_last, 1, vb.pp("theta_head"))?;
                Some((head, f64::from(min)))
            }
            ThetaP::Fixed { .. } => None,
        };
        let n_in = config.layers[0];
        let row = |v: &[f32]| -> Result<Tensor> {
            Tensor::from_slice(v, (1, v.len()), &device)?.to_dtype(dtype)
        };
        let scale = config
            .output_scale
            .clone()
            .unwrap_or_else(|| vec![1.0; OUTPUT_DIM]);
        debug_assert_eq!(config.input_mean.len(), n_in);
        Ok(Self {
            layers,
            theta_head,
            activation: config.activation,
            rest_dim,
            mean: row(&config.input_mean)?,
            std: row(&config.input_std)?,
            scale: row(&scale)?,
            dtype,
        })
    }

    /// Evaluates the network on raw (unnormalised) inputs `[B, in]` (any float dtype; converted
    /// to the weights' dtype). Returns `y` `[B, 2]` and, in ϑp head mode, `ϑp` `[B, 1]`
    /// (`None` in fixed mode: the constant is in the config).
    pub fn forward(&self, input: &Tensor) -> Result<(Tensor, Option<Tensor>)> {
        let n_in = self.input_dim();
        let n_prefix = n_in - self.rest_dim;
        let prefix = self.prefix(&input.narrow(1, 0, n_prefix)?)?;
        self.forward_with_prefix(&prefix, &input.narrow(1, n_prefix, self.rest_dim)?)
    }

    /// The first layer's pre-activation from the LiDAR block of the input alone, bias
    /// included: `W₀[:, :R] · norm(lidar) + b₀` `[B, hidden_0]` for `lidar` `[B, R]`, `R` the
    /// inputs less the observation's state inputs. Held over a period, it is what
    /// [`PolicyNet::forward_with_prefix`] completes (as `dcbf_core::policy::Policy::set_prefix`
    /// does for inference).
    pub fn prefix(&self, lidar: &Tensor) -> Result<Tensor> {
        let n_prefix = self.input_dim() - self.rest_dim;
        let x = lidar.to_dtype(self.dtype)?;
        let x = x
            .broadcast_sub(&self.mean.narrow(1, 0, n_prefix)?)?
            .broadcast_div(&self.std.narrow(1, 0, n_prefix)?)?;
        let layer = &self.layers[0];
        let w = layer.weight().narrow(1, 0, n_prefix)?;
        let h = x.matmul(&w.t()?)?;
        match layer.bias() {
            Some(b) => h.broadcast_add(b),
            None => Ok(h),
        }
    }

    /// Completes [`PolicyNet::prefix`] with the state inputs `rest` (raw, `[B, 4]` = `(δ, a, θ,
    /// v)` for the paper's observation, `[B, 5]` with `py` for the lane one) and runs the
    /// remaining layers. Same outputs as [`PolicyNet::forward`].
    pub fn forward_with_prefix(
        &self,
        prefix: &Tensor,
        rest: &Tensor,
    ) -> Result<(Tensor, Option<Tensor>)> {
        let n_prefix = self.input_dim() - self.rest_dim;
        let x = self.normalise_rest(rest)?;
        let w = self.layers[0].weight().narrow(1, n_prefix, self.rest_dim)?;
        let mut h = (prefix + x.matmul(&w.t()?)?)?;
        let n = self.layers.len();
        let mut h_last = None;
        for l in 0..n {
            if l > 0 {
                h = self.layers[l].forward(&h)?;
            }
            if l + 1 < n {
                h = match self.activation {
                    Activation::Relu => h.relu()?,
                    Activation::Tanh => h.tanh()?,
                };
                if l + 2 == n {
                    h_last = Some(h.clone());
                }
            }
        }
        let y = h.broadcast_mul(&self.scale)?;
        let theta = match (&self.theta_head, h_last) {
            (Some((head, min)), Some(hl)) => Some((softplus(&head.forward(&hl)?)? + *min)?),
            _ => None,
        };
        Ok((y, theta))
    }

    /// [`PolicyNet::forward_with_prefix`] through `tape`, one op for the layers after the
    /// prefix: the same values bit for bit, with the gradients of those layers' weights summed
    /// on the tape and handed to the store by [`NetTape::backward`] (see [`super::net_op`]).
    pub fn forward_taped(
        &self,
        tape: &NetTape,
        prefix: &Tensor,
        rest: &Tensor,
    ) -> Result<(Tensor, Option<Tensor>)> {
        let out = tape.apply(prefix, &self.normalise_rest(rest)?)?;
        let y = out.narrow(1, 0, OUTPUT_DIM)?.broadcast_mul(&self.scale)?;
        let theta = match &self.theta_head {
            Some((_, min)) => Some((softplus(&out.narrow(1, OUTPUT_DIM, 1)?)? + *min)?),
            None => None,
        };
        Ok((y, theta))
    }

    /// A tape for the evaluations of one loss ([`PolicyNet::forward_taped`]); it copies the
    /// weights, so make it after the last update. f64 weights only (training's dtype).
    pub fn tape(&self) -> Result<NetTape> {
        let dense: Vec<(Tensor, Option<Tensor>)> = self.layers[1..]
            .iter()
            .map(|l| (l.weight().clone(), l.bias().cloned()))
            .collect();
        let head = self
            .theta_head
            .as_ref()
            .map(|(h, _)| (h.weight().clone(), h.bias().cloned()));
        NetTape::new(
            self.activation,
            self.layers[0].weight(),
            self.rest_dim,
            &dense,
            head,
        )
    }

    /// The state inputs normalised, `(rest − mean) / std` over their columns.
    fn normalise_rest(&self, rest: &Tensor) -> Result<Tensor> {
        let n_prefix = self.input_dim() - self.rest_dim;
        rest.to_dtype(self.dtype)?
            .broadcast_sub(&self.mean.narrow(1, n_prefix, self.rest_dim)?)?
            .broadcast_div(&self.std.narrow(1, n_prefix, self.rest_dim)?)
    }

    /// Number of inputs, `layers[0]`.
    pub fn input_dim(&self) -> usize {
        self.mean.dims()[1]
    }
}

/// `max(z, 0) + ln(1 + exp(−|z|))`, the overflow-free softplus (same formula as `dcbf_core`).
pub fn softplus(z: &Tensor) -> Result<Tensor> {
    let tail = (z.abs()?.neg()?.exp()? + 1.0)?.log()?;
    z.relu()? + tail
}

/// The variables of `varmap` as safetensors bytes, every tensor converted to `dtype` (F32 or
/// F64), in name order.
pub fn varmap_bytes(varmap: &VarMap, dtype: DType) -> Result<Vec<u8>> {
    let data = varmap.data().lock().expect("VarMap mutex poisoned");
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let owned = names
        .into_iter()
        .map(|k| tensor_entry(k, data[k].as_tensor(), dtype))
        .collect::<Result<Vec<_>>>()?;
    drop(data);
    serialize(&owned)
}

/// One tensor's name, shape and little-endian bytes in `dtype` (F32 or F64).
pub fn tensor_entry(name: &str, t: &Tensor, dtype: DType) -> Result<(String, Vec<usize>, Vec<u8>)> {
    let flat = t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
    let bytes: Vec<u8> = match dtype {
        DType::F32 => flat
            .iter()
            .flat_map(|&v| (v as f32).to_le_bytes())
            .collect(),
        DType::F64 => flat.iter().flat_map(|v| v.to_le_bytes()).collect(),
        other => candle_core::bail!("cannot store tensors as {other:?}"),
    };
    Ok((name.to_owned(), t.dims().to_vec(), bytes))
}

/// Safetensors bytes of `(name, shape, bytes)` entries; the dtype is inferred from the byte
/// count (4 or 8 per element).
pub fn serialize(entries: &[(String, Vec<usize>, Vec<u8>)]) -> Result<Vec<u8>> {
    use safetensors::tensor::{Dtype, TensorView};
    let views = entries
        .iter()
        .map(|(name, shape, bytes)| {
            let count: usize = shape.iter().product::<usize>().max(1);
            let dt = if bytes.len() == 8 * count {
                Dtype::F64
            } else {
                Dtype::F32
            };
            TensorView::new(dt, shape.clone(), bytes)
                .map(|v| (name.as_str(), v))
                .map_err(|e| candle_core::Error::Msg(format!("safetensors: {e}")))
        })
        .collect::<Result<Vec<_>>>()?;
    safetensors::serialize(views, None)
        .map_err(|e| candle_core::Error::Msg(format!("safetensors: {e}")))
}

/// Writes `dir/model.safetensors` (every variable of `varmap`, converted to F32) and
/// `dir/model.json` (`config.to_json()`), each through a temporary file renamed into place,
/// creating `dir` if needed. The pair is what `dcbf_core::policy::Policy::from_bytes` reads.
pub fn save_model(varmap: &VarMap, config: &ModelConfig, dir: &Path) -> anyhow::Result<()> {
    let bytes = varmap_bytes(varmap, DType::F32)?;
    crate::files::write_atomic(&dir.join("model.safetensors"), &bytes)?;
    crate::files::write_atomic(&dir.join("model.json"), config.to_json().as_bytes())
}

/// Overwrites the variables of a [`PolicyNet`] of `config` held in `varmap` with seeded
/// values (candle's CPU generator cannot be seeded): every weight and bias of a layer with `n`
/// inputs uniform on [−1/√n, 1/√n), drawn from splitmix64(`seed`) in the order l0.weight
/// (row-major (out, in)), l0.bias, l1.weight, …, theta_head.weight, theta_head.bias — the
/// scheme of `dcbf_core::policy::Policy::random`, so the same seed gives the same network.
/// Each variable keeps its dtype; a missing variable is an error.
pub fn seed_varmap(varmap: &mut VarMap, config: &ModelConfig, seed: u64) -> Result<()> {
    let mut rng = SplitMix64::new(seed);
    let mut entries: Vec<(String, Vec<usize>, f32)> = Vec::new();
    for (i, pair) in config.layers.windows(2).enumerate() {
        let bound = 1.0 / (pair[0] as f32).sqrt();
        entries.push((format!("l{i}.weight"), vec![pair[1], pair[0]], bound));
        entries.push((format!("l{i}.bias"), vec![pair[1]], bound));
    }
    if let ThetaP::Head { .. } = config.theta_p {
        let hidden_last = config.layers[config.layers.len() - 2];
        let bound = 1.0 / (hidden_last as f32).sqrt();
        entries.push(("theta_head.weight".into(), vec![1, hidden_last], bound));
        entries.push(("theta_head.bias".into(), vec![1], bound));
    }
    for (name, shape, bound) in entries {
        let count: usize = shape.iter().product();
        let values: Vec<f32> = (0..count).map(|_| rng.uniform(bound)).collect();
        let (dtype, device) = {
            let data = varmap.data().lock().expect("VarMap mutex poisoned");
            match data.get(&name) {
                Some(v) => (v.dtype(), v.device().clone()),
                None => candle_core::bail!("seed_varmap: no variable `{name}` in the VarMap"),
            }
        };
        let t = Tensor::from_vec(values, shape, &device)?.to_dtype(dtype)?;
        varmap.set_one(&name, &t)?;
    }
    Ok(())
}

/// Convenience: a fresh [`VarMap`] and [`PolicyNet`] of `config` on the CPU in `dtype`,
/// seeded with [`seed_varmap`].
pub fn seeded_policy(config: &ModelConfig, dtype: DType, seed: u64) -> Result<(VarMap, PolicyNet)> {
    let mut varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, dtype, &Device::Cpu);
    let net = PolicyNet::new(config, vb)?;
    seed_varmap(&mut varmap, config, seed)?;
    Ok((varmap, net))
}

#[cfg(test)]
mod tests {
    use super::*;
    use dcbf_core::policy::{Kind, Policy, PolicyError};
    use std::collections::HashMap;

    fn temp_dir(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("candle_ops_{name}_{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    /// A config with non-trivial normalisation, output scale and a ϑp head.
    fn test_config(activation: Activation) -> ModelConfig {
        let mut c = ModelConfig::default_shape(Kind::Dcbf);
        c.activation = activation;
        let n = c.layers[0];
        c.input_mean = (0..n).map(|i| 0.3 * (i as f32).sin() + 1.0).collect();
        c.input_std = (0..n).map(|i| 0.5 + 0.1 * (i % 7) as f32).collect();
        c.output_scale = Some(vec![0.7, 3.5]);
        c.theta_p = ThetaP::Head { min: 0.25 };
        c
    }

    fn inputs(n: usize, count: usize, seed: u64) -> Vec<Vec<f32>> {
        let mut rng = SplitMix64::new(seed);
        (0..count)
            .map(|_| (0..n).map(|_| 1.0 + rng.uniform(3.0)).collect())
            .collect()
    }

    fn parity(activation: Activation, dtype: DType) -> f64 {
        let config = test_config(activation);
        let (varmap, net) = seeded_policy(&config, dtype, 42).unwrap();
        let dir = temp_dir(&format!("parity_{activation:?}_{dtype:?}"));
        save_model(&varmap, &config, &dir).unwrap();
        let json = std::fs::read(dir.join("model.json")).unwrap();
        let st = std::fs::read(dir.join("model.safetensors")).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        let mut policy = Policy::from_bytes(&json, &st).unwrap();
        // The seeding scheme is the core's: an F32 net is bit-identical to Policy::random.
        if dtype == DType::F32 {
            let reference = Policy::random(config.clone(), 42).unwrap();
            assert_eq!(
                reference.to_safetensors().unwrap(),
                policy.to_safetensors().unwrap()
            );
        }
        let n = config.layers[0];
        let xs = inputs(n, 50, 7);
        let flat: Vec<f32> = xs.iter().flatten().copied().collect();
        let batch = Tensor::from_vec(flat, (50, n), &Device::Cpu).unwrap();
        let (y, theta) = net.forward(&batch).unwrap();
        let y = y.to_dtype(DType::F64).unwrap().to_vec2::<f64>().unwrap();
        let theta = theta
            .unwrap()
            .to_dtype(DType::F64)
            .unwrap()
            .to_vec2::<f64>()
            .unwrap();
        assert_eq!(y.len(), 50);
        let mut worst = 0.0_f64;
        for (b, x) in xs.iter().enumerate() {
            let out = policy.forward(x).unwrap();
            let pairs = [
                (y[b][0], f64::from(out.y[0])),
                (y[b][1], f64::from(out.y[1])),
                (theta[b][0], f64::from(out.theta_p)),
            ];
            for (c, p) in pairs {
                let rel = (c - p).abs() / c.abs().max(p.abs()).max(1e-3);
                worst = worst.max(rel);
            }
        }
        worst
    }

    #[test]
    fn parity_with_core_policy_relu_f32() {
        let worst = parity(Activation::Relu, DType::F32);
        eprintln!("parity relu f32: max relative error {worst:e}");
        assert!(worst < 1e-5, "max relative error {worst}");
    }

    #[test]
    fn parity_with_core_policy_tanh_f32() {
        let worst = parity(Activation::Tanh, DType::F32);
        eprintln!("parity tanh f32: max relative error {worst:e}");
        assert!(worst < 1e-5, "max relative error {worst}");
    }

    #[test]
    fn parity_with_core_policy_f64_weights_saved_as_f32() {
        // An F64 VarMap is written as F32; the F32 rounding of the weights is the only gap.
        let worst = parity(Activation::Relu, DType::F64);
        eprintln!("parity relu f64-trained: max relative error {worst:e}");
        assert!(worst < 1e-5, "max relative error {worst}");
    }

    #[test]
    fn missing_layer_is_rejected_naming_the_tensor() {
        let config = test_config(Activation::Relu);
        let (varmap, _net) = seeded_policy(&config, DType::F32, 1).unwrap();
        // A file written for a network without the last layer.
        let mut tensors: HashMap<String, Tensor> = HashMap::new();
        {
            let data = varmap.data().lock().unwrap();
            let last = config.layers.len() - 2;
            for (k, v) in data.iter() {
                if !k.starts_with(&format!("l{last}.")) {
                    tensors.insert(k.clone(), v.as_tensor().clone());
                }
            }
        }
        let dir = temp_dir("missing");
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("model.safetensors");
        candle_core::safetensors::save(&tensors, &path).unwrap();
        let st = std::fs::read(&path).unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        let err = Policy::from_bytes(config.to_json().as_bytes(), &st).unwrap_err();
        let last = config.layers.len() - 2;
        assert_eq!(
            err,
            PolicyError::MissingTensor {
                name: format!("l{last}.weight")
            }
        );
        assert!(err.to_string().contains(&format!("l{last}.weight")));
    }

    #[test]
    fn fixed_theta_mode_has_no_head() {
        let mut config = test_config(Activation::Relu);
        config.theta_p = ThetaP::Fixed { value: 2.0 };
        let (varmap, net) = seeded_policy(&config, DType::F32, 3).unwrap();
        assert!(!varmap
            .data()
            .lock()
            .unwrap()
            .contains_key("theta_head.weight"));
        let x = Tensor::ones((4, config.layers[0]), DType::F64, &Device::Cpu).unwrap();
        let (y, theta) = net.forward(&x).unwrap();
        assert_eq!(y.dims(), &[4, 2]);
        assert!(theta.is_none());
    }
}
