//! The network itself: loading from safetensors bytes, the forward pass, export, random init.

use crate::rng::SplitMix64;
use std::fmt;

use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensorError, SafeTensors};

use super::config::{Activation, ModelConfig, ThetaP};
use super::error::PolicyError;

/// Width of the network's output. The only place this size is fixed:
/// [`ModelConfig::validate`] requires `layers.last() == OUTPUT_DIM`.
pub const OUTPUT_DIM: usize = 2;

/// Key of the ϑp head's weight, shape (1, hidden_last).
const HEAD_WEIGHT: &str = "theta_head.weight";
/// Key of the ϑp head's bias, shape (1).
const HEAD_BIAS: &str = "theta_head.bias";

/// One evaluation of the policy.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PolicyOutput {
    /// `output_scale ⊙ (last layer's output)`.
    pub y: [f32; OUTPUT_DIM],
    /// The dCBF gain ϑp: from the head, or the configured fixed value.
    pub theta_p: f32,
}

/// One affine layer. The weight is kept transposed, (in, out) row-major, so the product is a
/// sequence of column updates `acc += x[i] · W[:, i]` over contiguous memory.
#[derive(Clone)]
struct Dense {
    /// `weight_t[i * n_out + o]` = candle's `weight[o][i]`.
    weight_t: Vec<f32>,
    bias: Vec<f32>,
}

impl Dense {
    fn n_out(&self) -> usize {
        self.bias.len()
    }
}

/// Where ϑp comes from, resolved from the config and the tensors.
#[derive(Clone)]
enum Theta {
    /// `min + softplus(weight · h_last + bias)`; `weight` is the (1, hidden_last) head.
    Head {
        weight: Vec<f32>,
        bias: f32,
        min: f32,
    },
    /// A constant.
    Fixed(f32),
}

/// A loaded policy network with its scratch buffers.
///
/// Built by [`Policy::from_bytes`] or [`Policy::random`]; every check happens there, so
/// [`Policy::forward`] only checks its input. Evaluation allocates nothing.
#[derive(Clone)]
pub struct Policy {
    config: ModelConfig,
    dense: Vec<Dense>,
    theta: Theta,
    /// `config.output_scale` with the default (all 1) filled in.
    output_scale: Vec<f32>,
    /// Normalised input.
    norm: Vec<f32>,
    /// `acts[l]` is layer `l`'s output (activated for hidden layers).
    acts: Vec<Vec<f32>>,
    /// Number of inputs folded into `prefix_acc`, `None` when no valid prefix is set.
    prefix_len: Option<usize>,
    /// Layer 0's partial pre-activation (without bias) over the prefix inputs.
    prefix_acc: Vec<f32>,
    /// The kernel of the matrix–vector products, resolved against the CPU.
    dispatch: Dispatch,
}

impl fmt::Debug for Policy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Policy")
            .field("kind", &self.config.kind)
            .field("layers", &self.config.layers)
            .field("activation", &self.config.activation)
            .field("theta_p", &self.config.theta_p)
            .field("prefix_len", &self.prefix_len)
            .field("kernel", &self.dispatch.kernel())
            .finish_non_exhaustive()
    }
}

/// How the network's matrix–vector products are computed.
///
/// Every kernel adds each output's terms one by one in increasing input order, with a rounding
/// after each product and each sum (no fused multiply–add), so all kernels give bit-identical
/// outputs — natively and in wasm, on every CPU. They differ in speed only.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    /// Plain loops that the compiler vectorises for the build's baseline (SSE2 on x86-64,
    /// simd128 in wasm32), four inputs per pass over the outputs.
    Portable,
    /// Explicit 256-bit lanes, eight inputs per pass (x86-64-v3 CPUs — AVX2 and FMA — detected
    /// at run time).
    Avx2,
}

impl Kernel {
    /// The fastest kernel this CPU runs: [`Kernel::Avx2`] where available, else
    /// [`Kernel::Portable`].
    pub fn best() -> Self {
        if Self::Avx2.available() {
            Self::Avx2
        } else {
            Self::Portable
        }
    }

    /// Whether this CPU (and build target) runs the kernel.
    pub fn available(self) -> bool {
        Dispatch::new(self).is_some()
    }

    /// Its name, as [`Kernel::parse`] reads it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Portable => "portable",
            Self::Avx2 => "avx2",
        }
    }

    /// The kernel named `name` (`portable` or `avx2`).
    pub fn parse(name: &str) -> Option<Self> {
        [Self::Portable, Self::Avx2]
            .into_iter()
            .find(|k| k.name() == name)
    }
}

/// A kernel resolved against the CPU once, so that evaluation does not detect features again.
#[derive(Clone, Copy, Debug)]
enum Dispatch {
    Portable,
    #[cfg(target_arch = "x86_64")]
    Avx2(pulp::x86::V3),
}

impl Dispatch {
    /// `None` when the CPU lacks the kernel's instructions.
    fn new(kernel: Kernel) -> Option<Self> {
        match kernel {
            Kernel::Portable => Some(Self::Portable),
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2 => pulp::x86::V3::try_new().map(Self::Avx2),
            #[cfg(not(target_arch = "x86_64"))]
            Kernel::Avx2 => None,
        }
    }

    fn kernel(self) -> Kernel {
        match self {
            Self::Portable => Kernel::Portable,
            #[cfg(target_arch = "x86_64")]
            Self::Avx2(_) => Kernel::Avx2,
        }
    }

    /// `acc[o] += Σ_i x[i] · w_t[i·n_out + o]` (see [`accumulate_columns`] for the order).
    fn accumulate(self, acc: &mut [f32], w_t: &[f32], x: &[f32]) {
        match self {
            Self::Portable => accumulate_columns(acc, w_t, x),
            #[cfg(target_arch = "x86_64")]
            Self::Avx2(simd) => pulp::Simd::vectorize(simd, Columns8 { acc, w_t, x }),
        }
    }
}

/// `acc[o] += Σ_i x[i] · w_t[i·n_out + o]`, adding the terms one by one in increasing `i`
/// (two roundings per term, no reassociation), so splitting `x` into consecutive pieces and
/// calling this once per piece gives bit-identical results. The loop over `o` is independent
/// per lane and vectorises; four columns are applied per pass to save loads and stores of `acc`.
fn accumulate_columns(acc: &mut [f32], w_t: &[f32], x: &[f32]) {
    let n_out = acc.len();
    debug_assert_eq!(w_t.len(), x.len() * n_out);
    let mut blocks = w_t.chunks_exact(4 * n_out);
    let mut xs = x.chunks_exact(4);
    for (block, xb) in (&mut blocks).zip(&mut xs) {
        let (w0, rest) = block.split_at(n_out);
        let (w1, rest) = rest.split_at(n_out);
        let (w2, w3) = rest.split_at(n_out);
        let (x0, x1, x2, x3) = (xb[0], xb[1], xb[2], xb[3]);
        for ((((a, &c0), &c1), &c2), &c3) in acc.iter_mut().zip(w0).zip(w1).zip(w2).zip(w3) {
            let mut s = *a;
            s += x0 * c0;
            s += x1 * c1;
            s += x2 * c2;
            s += x3 * c3;
            *a = s;
        }
    }
    for (column, &xi) in blocks.remainder().chunks_exact(n_out).zip(xs.remainder()) {
        for (a, &c) in acc.iter_mut().zip(column) {
            *a += xi * c;
        }
    }
}

/// [`accumulate_columns`] in explicit SIMD lanes, eight columns per pass: each lane of `acc` is
/// loaded once, gets its eight terms in increasing `i`, and is stored once. Outputs past the
/// last full lane and inputs past the last full block of eight take the same terms in the same
/// order, so the sums are those of [`accumulate_columns`] bit for bit.
#[cfg(target_arch = "x86_64")]
struct Columns8<'a> {
    acc: &'a mut [f32],
    w_t: &'a [f32],
    x: &'a [f32],
}

#[cfg(target_arch = "x86_64")]
impl pulp::WithSimd for Columns8<'_> {
    type Output = ();

    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, simd: S) {
        const K: usize = 8;
        let Columns8 { acc, w_t, x } = self;
        let n_out = acc.len();
        debug_assert_eq!(w_t.len(), x.len() * n_out);
        let lanes = core::mem::size_of::<S::f32s>() / core::mem::size_of::<f32>();
        let mut blocks = w_t.chunks_exact(K * n_out);
        let mut xs = x.chunks_exact(K);
        for (block, xb) in (&mut blocks).zip(&mut xs) {
            let columns: [&[f32]; K] = core::array::from_fn(|k| &block[k * n_out..][..n_out]);
            let splat: [S::f32s; K] = core::array::from_fn(|k| simd.splat_f32s(xb[k]));
            let vectors: [&[S::f32s]; K] = core::array::from_fn(|k| S::as_simd_f32s(columns[k]).0);
            let (head, tail) = S::as_mut_simd_f32s(acc);
            for (j, a) in head.iter_mut().enumerate() {
                let mut s = *a;
                for k in 0..K {
                    s = simd.add_f32s(s, simd.mul_f32s(splat[k], vectors[k][j]));
                }
                *a = s;
            }
            let done = head.len() * lanes;
            for (j, a) in tail.iter_mut().enumerate() {
                let mut s = *a;
                for k in 0..K {
                    s += xb[k] * columns[k][done + j];
                }
                *a = s;
            }
        }
        accumulate_columns(acc, blocks.remainder(), xs.remainder());
    }
}

/// `dst = (src − mean) / std`, elementwise.
fn normalise(dst: &mut [f32], src: &[f32], mean: &[f32], std: &[f32]) {
    for (((d, &x), &m), &s) in dst.iter_mut().zip(src).zip(mean).zip(std) {
        *d = (x - m) / s;
    }
}

/// The first non-finite entry of `values`, reported at `offset + i`.
fn check_input(values: &[f32], offset: usize) -> Result<(), PolicyError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(i) => Err(PolicyError::NonFiniteInput { index: offset + i }),
        None => Ok(()),
    }
}

/// `max(z, 0) + ln(1 + exp(−|z|))`: never overflows, accurate for large |z|.
fn softplus(z: f32) -> f32 {
    z.max(0.0) + libm::log1pf(libm::expf(-z.abs()))
}

/// Reads tensor `name`, checking dtype F32, shape `expected` and finiteness.
fn load_tensor(
    st: &SafeTensors<'_>,
    name: &str,
    expected: &[usize],
) -> Result<Vec<f32>, PolicyError> {
    let view = st.tensor(name).map_err(|e| match e {
        SafeTensorError::TensorNotFound(_) => PolicyError::MissingTensor {
            name: name.to_owned(),
        },
        other => PolicyError::Safetensors {
            reason: other.to_string(),
        },
    })?;
    if view.dtype() != Dtype::F32 {
        return Err(PolicyError::Dtype {
            name: name.to_owned(),
            found: format!("{:?}", view.dtype()),
        });
    }
    if view.shape() != expected {
        return Err(PolicyError::Shape {
            name: name.to_owned(),
            expected: expected.to_vec(),
            found: view.shape().to_vec(),
        });
    }
    let values: Vec<f32> = view
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    if let Some(index) = values.iter().position(|v| !v.is_finite()) {
        return Err(PolicyError::NonFinite {
            name: name.to_owned(),
            index,
        });
    }
    Ok(values)
}

/// Transposes a row-major (rows, cols) matrix into row-major (cols, rows).
fn transpose(m: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut t = vec![0.0; m.len()];
    for r in 0..rows {
        for c in 0..cols {
            t[c * rows + r] = m[r * cols + c];
        }
    }
    t
}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

impl Policy {
    /// Loads a model from the bytes of `model.json` and `model.safetensors`.
    ///
    /// Checks, in this order: the JSON ([`ModelConfig::from_json`]), the safetensors container,
    /// then for each layer `l{i}.weight` (out, in) and `l{i}.bias` (out) — present, F32, right
    /// shape, all finite — then `theta_head.weight` (1, hidden_last) and `theta_head.bias` (1)
    /// when ϑp mode is `head`, and finally that no other tensor is present (the alphabetically
    /// first extra one is reported; with mode `fixed` that catches stray `theta_head.*`).
    /// Safetensors `__metadata__` is ignored.
    pub fn from_bytes(json: &[u8], safetensors: &[u8]) -> Result<Self, PolicyError> {
        let config = ModelConfig::from_json(json)?;
        let st = SafeTensors::deserialize(safetensors).map_err(|e| PolicyError::Safetensors {
            reason: e.to_string(),
        })?;
        let mut used = Vec::new();
        let mut dense = Vec::with_capacity(config.layers.len() - 1);
        for (i, pair) in config.layers.windows(2).enumerate() {
            let (n_in, n_out) = (pair[0], pair[1]);
            let w_name = format!("l{i}.weight");
            let b_name = format!("l{i}.bias");
            let weight = load_tensor(&st, &w_name, &[n_out, n_in])?;
            let bias = load_tensor(&st, &b_name, &[n_out])?;
            used.push(w_name);
            used.push(b_name);
            dense.push(Dense {
                weight_t: transpose(&weight, n_out, n_in),
                bias,
            });
        }
        let theta = match config.theta_p {
            ThetaP::Head { min } => {
                let hidden_last = config.layers[config.layers.len() - 2];
                let weight = load_tensor(&st, HEAD_WEIGHT, &[1, hidden_last])?;
                let bias = load_tensor(&st, HEAD_BIAS, &[1])?;
                used.push(HEAD_WEIGHT.to_owned());
                used.push(HEAD_BIAS.to_owned());
                Theta::Head {
                    weight,
                    bias: bias[0],
                    min,
                }
            }
            ThetaP::Fixed { value } => Theta::Fixed(value),
        };
        let mut names = st.names();
        names.sort_unstable();
        if let Some(extra) = names.iter().find(|n| !used.iter().any(|u| u == *n)) {
            return Err(PolicyError::UnexpectedTensor {
                name: (*extra).to_owned(),
            });
        }
        Ok(Self::assemble(config, dense, theta))
    }

    /// A network of `config` with seeded random weights, PyTorch-style: every weight and bias
    /// of a layer with `n` inputs is uniform on [−1/√n, 1/√n), drawn from splitmix64(`seed`)
    /// in the order l0.weight (row-major (out, in)), l0.bias, l1.weight, …, theta_head.weight,
    /// theta_head.bias. The same seed gives the same network on every platform.
    pub fn random(config: ModelConfig, seed: u64) -> Result<Self, PolicyError> {
        config.validate()?;
        let mut rng = SplitMix64::new(seed);
        let mut dense = Vec::with_capacity(config.layers.len() - 1);
        for pair in config.layers.windows(2) {
            let (n_in, n_out) = (pair[0], pair[1]);
            let bound = 1.0 / (n_in as f32).sqrt();
            let weight: Vec<f32> = (0..n_out * n_in).map(|_| rng.uniform(bound)).collect();
            let bias = (0..n_out).map(|_| rng.uniform(bound)).collect();
            dense.push(Dense {
                weight_t: transpose(&weight, n_out, n_in),
                bias,
            });
        }
        let theta = match config.theta_p {
            ThetaP::Head { min } => {
                let hidden_last = config.layers[config.layers.len() - 2];
                let bound = 1.0 / (hidden_last as f32).sqrt();
                let weight = (0..hidden_last).map(|_| rng.uniform(bound)).collect();
                let bias = rng.uniform(bound);
                Theta::Head { weight, bias, min }
            }
            ThetaP::Fixed { value } => Theta::Fixed(value),
        };
        Ok(Self::assemble(config, dense, theta))
    }

    /// Builds the policy and its scratch buffers from checked parts.
    fn assemble(config: ModelConfig, dense: Vec<Dense>, theta: Theta) -> Self {
        let output_scale = config
            .output_scale
            .clone()
            .unwrap_or_else(|| vec![1.0; OUTPUT_DIM]);
        let norm = vec![0.0; config.layers[0]];
        let acts = dense.iter().map(|d| vec![0.0; d.n_out()]).collect();
        let prefix_acc = vec![0.0; dense[0].n_out()];
        Policy {
            config,
            dense,
            theta,
            output_scale,
            norm,
            acts,
            prefix_len: None,
            prefix_acc,
            dispatch: Dispatch::new(Kernel::best()).unwrap_or(Dispatch::Portable),
        }
    }

    /// The kernel evaluation uses: [`Kernel::best`] unless [`Policy::set_kernel`] chose another.
    pub fn kernel(&self) -> Kernel {
        self.dispatch.kernel()
    }

    /// Evaluates with `kernel` from now on. Every kernel gives bit-identical outputs (see
    /// [`Kernel`]), so this changes speed only; a kernel this CPU lacks is an error and
    /// changes nothing.
    pub fn set_kernel(&mut self, kernel: Kernel) -> Result<(), PolicyError> {
        self.dispatch = Dispatch::new(kernel).ok_or(PolicyError::KernelUnavailable {
            kernel: kernel.name(),
        })?;
        Ok(())
    }

    /// The model's configuration (the parsed `model.json`).
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Length of the raw input vector, `layers[0]`.
    pub fn input_dim(&self) -> usize {
        self.config.layers[0]
    }

    /// Evaluates the network on a raw (unnormalised) input of length [`Policy::input_dim`].
    ///
    /// f32 throughout; each pre-activation is `(Σ_i W[o][i]·x_norm[i]) + b[o]` with the sum taken
    /// in increasing `i`. Errors on a wrong length, a non-finite value, or a non-finite output
    /// ([`PolicyError::NonFiniteOutput`]: the input overflows f32 inside the network); the policy
    /// stays usable.
    /// Allocates nothing.
    pub fn forward(&mut self, input: &[f32]) -> Result<PolicyOutput, PolicyError> {
        let n = self.input_dim();
        if input.len() != n {
            return Err(PolicyError::Input {
                expected: n,
                found: input.len(),
            });
        }
        check_input(input, 0)?;
        normalise(
            &mut self.norm,
            input,
            &self.config.input_mean,
            &self.config.input_std,
        );
        let acc = &mut self.acts[0];
        acc.fill(0.0);
        self.dispatch
            .accumulate(acc, &self.dense[0].weight_t, &self.norm);
        self.finish()
    }

    /// Caches the first layer's partial product with the first `prefix.len()` (raw) inputs,
    /// e.g. the LiDAR distances that stay fixed over a control period, for
    /// [`Policy::forward_with_prefix`]. An empty prefix or a full-length one are allowed.
    ///
    /// On error (prefix longer than the input, non-finite value) any previous prefix is
    /// discarded, so a stale prefix is never used silently.
    pub fn set_prefix(&mut self, prefix: &[f32]) -> Result<(), PolicyError> {
        self.prefix_len = None;
        let n = self.input_dim();
        let k = prefix.len();
        if k > n {
            return Err(PolicyError::PrefixTooLong { max: n, found: k });
        }
        check_input(prefix, 0)?;
        normalise(
            &mut self.norm[..k],
            prefix,
            &self.config.input_mean[..k],
            &self.config.input_std[..k],
        );
        let first = &self.dense[0];
        self.prefix_acc.fill(0.0);
        self.dispatch.accumulate(
            &mut self.prefix_acc,
            &first.weight_t[..k * first.n_out()],
            &self.norm[..k],
        );
        self.prefix_len = Some(k);
        Ok(())
    }

    /// Evaluates the network on the cached prefix followed by `rest`
    /// (`rest.len() == input_dim − prefix.len()`).
    ///
    /// Bit-identical to [`Policy::forward`] on the concatenated input, because the first layer's
    /// sum is continued from the cached partial sum in the same order. A non-finite value is
    /// reported at its index in the concatenated input. Allocates nothing.
    pub fn forward_with_prefix(&mut self, rest: &[f32]) -> Result<PolicyOutput, PolicyError> {
        let k = self.prefix_len.ok_or(PolicyError::PrefixNotSet)?;
        let expected = self.input_dim() - k;
        if rest.len() != expected {
            return Err(PolicyError::Input {
                expected,
                found: rest.len(),
            });
        }
        check_input(rest, k)?;
        normalise(
            &mut self.norm[k..],
            rest,
            &self.config.input_mean[k..],
            &self.config.input_std[k..],
        );
        let first = &self.dense[0];
        let acc = &mut self.acts[0];
        acc.copy_from_slice(&self.prefix_acc);
        self.dispatch
            .accumulate(acc, &first.weight_t[k * first.n_out()..], &self.norm[k..]);
        self.finish()
    }

    /// Given layer 0's bias-free sum in `acts[0]`, finishes the network; an output that is not
    /// finite (a finite but extreme input, or weights, overflowing f32) is an error.
    fn finish(&mut self) -> Result<PolicyOutput, PolicyError> {
        let n_layers = self.dense.len();
        let activation = self.config.activation;
        for l in 0..n_layers {
            let (done, todo) = self.acts.split_at_mut(l);
            let out = &mut todo[0];
            let layer = &self.dense[l];
            if l > 0 {
                out.fill(0.0);
                self.dispatch.accumulate(out, &layer.weight_t, &done[l - 1]);
            }
            for (a, &b) in out.iter_mut().zip(&layer.bias) {
                *a += b;
            }
            if l + 1 < n_layers {
                match activation {
                    Activation::Relu => out.iter_mut().for_each(|a| *a = a.max(0.0)),
                    Activation::Tanh => out.iter_mut().for_each(|a| *a = libm::tanhf(*a)),
                }
            }
        }
        let theta_p = match &self.theta {
            Theta::Head { weight, bias, min } => {
                // Head mode is validated to have a hidden layer, so `n_layers >= 2`.
                let hidden = &self.acts[n_layers - 2];
                let mut z = 0.0f32;
                for (&w, &h) in weight.iter().zip(hidden) {
                    z += w * h;
                }
                min + softplus(z + bias)
            }
            Theta::Fixed(value) => *value,
        };
        let mut y = [0.0; OUTPUT_DIM];
        for ((y, &o), &s) in y
            .iter_mut()
            .zip(&self.acts[n_layers - 1])
            .zip(&self.output_scale)
        {
            *y = s * o;
        }
        if let Some(i) = y.iter().position(|v| !v.is_finite()) {
            return Err(PolicyError::NonFiniteOutput {
                output: format!("y[{i}]"),
            });
        }
        if !theta_p.is_finite() {
            return Err(PolicyError::NonFiniteOutput {
                output: "theta_p".to_owned(),
            });
        }
        Ok(PolicyOutput { y, theta_p })
    }

    /// The weights as `model.safetensors` bytes with candle-nn's keys and layouts
    /// (`l{i}.weight` (out, in), `l{i}.bias` (out), plus `theta_head.*` in head mode), all F32.
    /// [`Policy::from_bytes`] reads them back to a bit-identical network.
    pub fn to_safetensors(&self) -> Result<Vec<u8>, PolicyError> {
        let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
        for (i, (layer, pair)) in self
            .dense
            .iter()
            .zip(self.config.layers.windows(2))
            .enumerate()
        {
            let (n_in, n_out) = (pair[0], pair[1]);
            let weight = transpose(&layer.weight_t, n_in, n_out);
            owned.push((
                format!("l{i}.weight"),
                vec![n_out, n_in],
                f32_bytes(&weight),
            ));
            owned.push((format!("l{i}.bias"), vec![n_out], f32_bytes(&layer.bias)));
        }
        if let Theta::Head { weight, bias, .. } = &self.theta {
            owned.push((
                HEAD_WEIGHT.to_owned(),
                vec![1, weight.len()],
                f32_bytes(weight),
            ));
            owned.push((HEAD_BIAS.to_owned(), vec![1], f32_bytes(&[*bias])));
        }
        let to_err = |e: SafeTensorError| PolicyError::Safetensors {
            reason: e.to_string(),
        };
        let views = owned
            .iter()
            .map(|(name, shape, bytes)| {
                TensorView::new(Dtype::F32, shape.clone(), bytes).map(|v| (name.as_str(), v))
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(to_err)?;
        safetensors::serialize(views, None).map_err(to_err)
    }

    /// Address and capacity of every scratch buffer, for checking that evaluation does not
    /// reallocate (the values are the same before and after any number of calls).
    pub fn scratch_layout(&self) -> Vec<(usize, usize)> {
        std::iter::once(&self.norm)
            .chain(&self.acts)
            .chain(std::iter::once(&self.prefix_acc))
            .map(|v| (v.as_ptr() as usize, v.capacity()))
            .collect()
    }
}
