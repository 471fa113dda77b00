//! The policy network after its first layer's LiDAR block, as one candle op with a hand-written
//! backward: what a training step evaluates forty times per sequence (four RK4 stages, ten
//! periods).
//!
//! Through candle's graph one evaluation is some twenty tensor operations, and its backward as
//! many again, each allocating its result, zeroing and adding its gradient, and adding every
//! use's weight gradient, transposed, into the weight's. This op does the same arithmetic in one
//! node: the same matrix products, made by the same calls with the same layouts
//! ([`BackendStorage::matmul`], which candle's graph calls), and the same element-wise
//! operations in the same order, so its outputs and gradients are bit-identical to the graph's
//! ([`PolicyNet::forward_with_prefix`](super::policy_net::PolicyNet::forward_with_prefix), kept
//! as the reference and checked against it bit for bit in the tests). The weight gradients do
//! not go through candle's store: each use adds them, contiguously and in place, into its
//! [`NetTape`]'s accumulators, in the order candle would have added them (the order it runs the
//! backward of the uses), and [`NetTape::backward`] hands them to the store once.
//!
//! The first layer's LiDAR block (`prefix`, computed once per period) stays in candle's graph,
//! as do the input normalisation, the output scale and ϑp's softplus. The op computes in f64,
//! training's dtype.

use std::sync::{Arc, Mutex};

use candle_core::backend::BackendStorage;
use candle_core::backprop::GradStore;
use candle_core::{CpuStorage, CustomOp2, Device, Layout, Result, Shape, Storage, Tensor};
use dcbf_core::policy::Activation;

use super::barrier_op::read_2d;
use super::fma_product::{gemm_main_path, product, Isa, Store, Strided};

fn err(msg: impl std::fmt::Display) -> candle_core::Error {
    candle_core::Error::Msg(format!("network op: {msg}"))
}

fn not_f64(dtype: candle_core::DType) -> candle_core::Error {
    err(format!("computes in f64, got {dtype:?} (train in f64)"))
}

fn into_f64(s: CpuStorage) -> Result<Vec<f64>> {
    match s {
        CpuStorage::F64(v) => Ok(v),
        other => Err(not_f64(other.dtype())),
    }
}

fn f64s(s: &CpuStorage) -> Result<&[f64]> {
    match s {
        CpuStorage::F64(v) => Ok(v),
        other => Err(not_f64(other.dtype())),
    }
}

/// An f64 tensor's values as a row-major (rows, cols) vector, whatever its layout.
fn values_2d(t: &Tensor) -> Result<(usize, usize, Vec<f64>)> {
    if t.dtype() != candle_core::DType::F64 {
        return Err(not_f64(t.dtype()));
    }
    let (storage, layout) = t.storage_and_layout();
    let Storage::Cpu(s) = &*storage else {
        return Err(err("runs on the CPU"));
    };
    read_2d(s, layout, "network op")
}

/// `out (m, n) ⊕= A (m, k) · B (k, n)` by the FMA kernel when candle's matmul of the same
/// product, its left operand's column stride `lhs_cs` and right operand's row stride `rhs_rs`
/// as candle sees them, would round exactly as the kernel does; `false` (and `out` untouched)
/// when the caller must use candle's matmul.
#[allow(clippy::too_many_arguments)]
fn try_product(
    (m, n, k): (usize, usize, usize),
    (lhs_cs, rhs_rs): (usize, usize),
    a: Strided<'_>,
    b: &[f64],
    b_rs: usize,
    out: &mut [f64],
    store: Store<'_>,
) -> Result<bool> {
    if !gemm_main_path((m, n, k), lhs_cs, rhs_rs) {
        return Ok(false);
    }
    Ok(product(Isa::Best, (m, n, k), a, b, b_rs, out, store)
        .map_err(err)?
        .is_some())
}

/// Row-major (rows, `cols`) values as the left operand.
fn rows(data: &[f64], cols: usize) -> Strided<'_> {
    Strided {
        data,
        offset: 0,
        rs: cols,
        cs: 1,
    }
}

/// `acc += aᵀ · g` for `a` (b, n_in) as `a_layout` lays it out and row-major `g` (b, n_out):
/// one use's weight gradient, (n_in, n_out), by the call candle's matmul backward makes
/// (`lhs.t().matmul(grad)`), added into the sum.
fn add_weight_grad(
    acc: &mut [f64],
    a: &CpuStorage,
    a_layout: &Layout,
    g: &[f64],
    (b, n_in, n_out): (usize, usize, usize),
) -> Result<()> {
    let a_t = a_layout.transpose(0, 1)?;
    let st = a_layout.stride();
    let lhs = Strided {
        data: f64s(a)?,
        offset: a_layout.start_offset(),
        rs: st[1],
        cs: st[0],
    };
    let shape = (n_in, n_out, b);
    if try_product(shape, (st[0], n_out), lhs, g, n_out, acc, Store::Accumulate)? {
        return Ok(());
    }
    let g = CpuStorage::F64(g.to_vec());
    let w = into_f64(a.matmul(
        &g,
        (1, n_in, n_out, b),
        &a_t,
        &Layout::contiguous((b, n_out)),
    )?)?;
    add_into(acc, &w);
    Ok(())
}

/// `acc += Σ_rows g`, the rows summed first, from zero, as candle's broadcast backward does.
fn add_bias_grad(acc: &mut [f64], g: &[f64]) {
    let n = acc.len();
    let mut sum = vec![0.0; n];
    for row in g.chunks_exact(n) {
        for (s, v) in sum.iter_mut().zip(row) {
            *s += v;
        }
    }
    add_into(acc, &sum);
}

/// Row-major (rows, cols) values transposed to (cols, rows).
fn transposed(v: &[f64], rows: usize, cols: usize) -> Vec<f64> {
    (0..cols)
        .flat_map(|c| (0..rows).map(move |r| v[r * cols + c]))
        .collect()
}

fn add_into(acc: &mut [f64], g: &[f64]) {
    for (a, v) in acc.iter_mut().zip(g) {
        *a += v;
    }
}

/// A dense layer after the first: its weight (out, in) as the variable holds it, the same
/// transposed (in, out) for the forward product, and its bias.
struct Dense {
    weight: CpuStorage,
    weight_t: Vec<f64>,
    bias: Vec<f64>,
    n_in: usize,
    n_out: usize,
}

impl Dense {
    fn of(weight: &Tensor, bias: Option<&Tensor>) -> Result<Self> {
        let (n_out, n_in, w) = values_2d(weight)?;
        let bias = match bias {
            Some(b) => b.to_vec1::<f64>()?,
            None => vec![0.0; n_out],
        };
        Ok(Self {
            weight_t: transposed(&w, n_out, n_in),
            weight: CpuStorage::F64(w),
            bias,
            n_in,
            n_out,
        })
    }

    /// `x · Wᵀ + bias` for row-major `x` (b, n_in), as `candle_nn::Linear` computes it.
    fn forward(&self, x: &CpuStorage, b: usize) -> Result<Vec<f64>> {
        let mut y = vec![0.0; b * self.n_out];
        let (shape, x_rows) = ((b, self.n_out, self.n_in), rows(f64s(x)?, self.n_in));
        let bias = Store::AddRow(&self.bias);
        if try_product(
            shape,
            (1, 1),
            x_rows,
            &self.weight_t,
            self.n_out,
            &mut y,
            bias,
        )? {
            return Ok(y);
        }
        let w_t = Layout::contiguous((self.n_out, self.n_in)).transpose(0, 1)?;
        let x_layout = Layout::contiguous((b, self.n_in));
        let mut y =
            into_f64(x.matmul(&self.weight, (1, b, self.n_out, self.n_in), &x_layout, &w_t)?)?;
        for row in y.chunks_exact_mut(self.n_out) {
            for (v, c) in row.iter_mut().zip(&self.bias) {
                *v += c;
            }
        }
        Ok(y)
    }

    /// The input's gradient for the output's gradient `g` (b, n_out): `g · W`.
    fn input_grad(&self, g: &[f64], b: usize) -> Result<Vec<f64>> {
        let mut gx = vec![0.0; b * self.n_in];
        let (shape, g_rows) = ((b, self.n_in, self.n_out), rows(g, self.n_out));
        let w = f64s(&self.weight)?;
        if try_product(
            shape,
            (1, self.n_in),
            g_rows,
            w,
            self.n_in,
            &mut gx,
            Store::Write,
        )? {
            return Ok(gx);
        }
        let g = CpuStorage::F64(g.to_vec());
        let g_layout = Layout::contiguous((b, self.n_out));
        let w = Layout::contiguous((self.n_out, self.n_in));
        into_f64(g.matmul(&self.weight, (1, b, self.n_in, self.n_out), &g_layout, &w)?)
    }

    /// Adds this use's gradients for the input `x` (b, n_in) and output gradient `g` to the
    /// sums and returns the input's gradient.
    fn backward(
        &self,
        x: &CpuStorage,
        g: Vec<f64>,
        b: usize,
        (w_sum, b_sum): &mut (Vec<f64>, Vec<f64>),
    ) -> Result<Vec<f64>> {
        add_bias_grad(b_sum, &g);
        let x_layout = Layout::contiguous((b, self.n_in));
        add_weight_grad(w_sum, x, &x_layout, &g, (b, self.n_in, self.n_out))?;
        self.input_grad(&g, b)
    }
}

/// The weights a tape's uses read, copied once per tape.
struct Layers {
    activation: Activation,
    /// The first layer's weight (hidden₀, inputs), of which the op reads the state columns.
    first: CpuStorage,
    /// Its state columns transposed, (state inputs, hidden₀), for the forward product.
    rest_t: Vec<f64>,
    n_inputs: usize,
    n_prefix: usize,
    n_rest: usize,
    n_hidden0: usize,
    /// Layers 1…, the last one the output layer.
    dense: Vec<Dense>,
    head: Option<Dense>,
}

impl Layers {
    /// The first layer's state columns, (hidden₀, state inputs), as `W₀.narrow(1, R, ·)`.
    fn rest_columns(&self) -> Result<Layout> {
        Layout::contiguous((self.n_hidden0, self.n_inputs)).narrow(1, self.n_prefix, self.n_rest)
    }

    fn outputs(&self) -> usize {
        self.dense.last().map_or(0, |d| d.n_out) + usize::from(self.head.is_some())
    }

    fn act(&self, pre: &[f64]) -> CpuStorage {
        CpuStorage::F64(match self.activation {
            Activation::Relu => pre.iter().map(|v| v.max(0f64)).collect(),
            Activation::Tanh => pre.iter().map(|v| v.tanh()).collect(),
        })
    }

    /// The pre-activation's gradient from the activation's, `0 + g · (pre ≥ 0)` or
    /// `0 − g · (t² − 1)`, as candle's backward of relu and tanh computes it.
    fn act_grad(&self, g: &[f64], pre: &[f64], act: &[f64]) -> Vec<f64> {
        match self.activation {
            Activation::Relu => g
                .iter()
                .zip(pre)
                .map(|(g, p)| 0.0 + g * if *p >= 0.0 { 1.0 } else { 0.0 })
                .collect(),
            Activation::Tanh => g
                .iter()
                .zip(act)
                .map(|(g, t)| 0.0 - g * (t * t - 1.0))
                .collect(),
        }
    }
}

/// The weight gradients of a tape's uses, summed.
struct Sums {
    /// The first layer's state columns, (state inputs, hidden₀).
    rest: Vec<f64>,
    /// Per dense layer: the weight's, (in, out), and the bias's.
    dense: Vec<(Vec<f64>, Vec<f64>)>,
    head: Option<(Vec<f64>, Vec<f64>)>,
    consumed: bool,
}

/// The variables the gradients belong to (their tensors, whose ids key the store).
struct Targets {
    first: Tensor,
    dense: Vec<(Tensor, Option<Tensor>)>,
    head: Option<(Tensor, Option<Tensor>)>,
}

/// The shared state of one loss's network evaluations: the weights they read and the sums of
/// their weight gradients. Make one per loss ([`super::policy_net::PolicyNet::tape`]), evaluate
/// with [`NetTape::apply`], and take the gradients with [`NetTape::backward`].
pub struct NetTape {
    layers: Arc<Layers>,
    sums: Arc<Mutex<Sums>>,
    targets: Targets,
}

impl std::fmt::Debug for NetTape {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NetTape")
            .field("layers", &(self.layers.dense.len() + 1))
            .finish()
    }
}

impl NetTape {
    /// A tape over the network whose first layer's weight is `first` (hidden₀, inputs), with
    /// `n_rest` state inputs after the LiDAR block, dense layers `dense` (weight, bias) after
    /// it (the last one the output layer) and optionally a ϑp head reading the last hidden
    /// layer.
    pub(crate) fn new(
        activation: Activation,
        first: &Tensor,
        n_rest: usize,
        dense: &[(Tensor, Option<Tensor>)],
        head: Option<(Tensor, Option<Tensor>)>,
    ) -> Result<Self> {
        let (n_hidden0, n_inputs, w0) = values_2d(first)?;
        if n_rest >= n_inputs || dense.is_empty() {
            return Err(err(format!(
                "{n_rest} state inputs of {n_inputs}, {} layers after the first",
                dense.len()
            )));
        }
        let n_prefix = n_inputs - n_rest;
        let rest_t = (0..n_rest)
            .flat_map(|c| (0..n_hidden0).map(move |o| (o, c)))
            .map(|(o, c)| w0[o * n_inputs + n_prefix + c])
            .collect();
        let layers = Layers {
            activation,
            rest_t,
            first: CpuStorage::F64(w0),
            n_inputs,
            n_prefix,
            n_rest,
            n_hidden0,
            dense: dense
                .iter()
                .map(|(w, b)| Dense::of(w, b.as_ref()))
                .collect::<Result<_>>()?,
            head: head
                .as_ref()
                .map(|(w, b)| Dense::of(w, b.as_ref()))
                .transpose()?,
        };
        let zeros = |d: &Dense| (vec![0.0; d.n_in * d.n_out], vec![0.0; d.n_out]);
        let sums = Sums {
            rest: vec![0.0; n_rest * n_hidden0],
            dense: layers.dense.iter().map(zeros).collect(),
            head: layers.head.as_ref().map(zeros),
            consumed: false,
        };
        Ok(Self {
            layers: Arc::new(layers),
            sums: Arc::new(Mutex::new(sums)),
            targets: Targets {
                first: first.clone(),
                dense: dense.to_vec(),
                head,
            },
        })
    }

    /// The network from the first layer's LiDAR part `prefix` `[B, hidden₀]` (bias included)
    /// and the normalised state inputs `rest` `[B, state inputs]`: `[B, outputs]`, the output
    /// layer's values (before the output scale) and, with a ϑp head, the head's pre-activation
    /// as the last column.
    pub fn apply(&self, prefix: &Tensor, rest: &Tensor) -> Result<Tensor> {
        prefix.apply_op2(
            rest,
            NetUse {
                layers: self.layers.clone(),
                sums: self.sums.clone(),
                saved: Mutex::new(None),
            },
        )
    }

    /// `loss.backward()` with the weight gradients of this tape's uses added to the store. A
    /// tape's sums are handed over once: a second call is an error.
    pub fn backward(&self, loss: &Tensor) -> Result<GradStore> {
        let mut grads = loss.backward()?;
        let mut sums = self
            .sums
            .lock()
            .map_err(|_| err("a backward pass panicked"))?;
        if sums.consumed {
            return Err(err("this tape's gradients were already taken"));
        }
        sums.consumed = true;
        let l = &*self.layers;
        // The first layer: its state columns' sums join the LiDAR columns' gradient, which
        // candle's graph summed through the prefix (its state columns there are zero).
        let first = &self.targets.first;
        let mut g0 = match grads.get(first) {
            Some(g) => values_2d(g)?.2,
            None => vec![0.0; l.n_hidden0 * l.n_inputs],
        };
        for r in 0..l.n_rest {
            for o in 0..l.n_hidden0 {
                g0[o * l.n_inputs + l.n_prefix + r] += sums.rest[r * l.n_hidden0 + o];
            }
        }
        let g0 = Tensor::from_vec(g0, (l.n_hidden0, l.n_inputs), &Device::Cpu)?;
        grads.insert(first, g0);
        let head = match (&l.head, &sums.head, &self.targets.head) {
            (Some(d), Some(s), Some(t)) => Some(((d, s), t)),
            _ => None,
        };
        let layers = l.dense.iter().zip(&sums.dense).zip(&self.targets.dense);
        for ((d, (w_sum, b_sum)), (w, b)) in layers.chain(head) {
            // (in, out) back to the variable's (out, in).
            let mut g = vec![0.0; d.n_out * d.n_in];
            for i in 0..d.n_in {
                for o in 0..d.n_out {
                    g[o * d.n_in + i] = w_sum[i * d.n_out + o];
                }
            }
            add_grad(
                &mut grads,
                w,
                Tensor::from_vec(g, (d.n_out, d.n_in), &Device::Cpu)?,
            )?;
            if let Some(b) = b {
                let g = Tensor::from_vec(b_sum.clone(), d.n_out, &Device::Cpu)?;
                add_grad(&mut grads, b, g)?;
            }
        }
        Ok(grads)
    }
}

/// Adds `g` to `var`'s gradient in the store (inserting it if there is none).
fn add_grad(grads: &mut GradStore, var: &Tensor, g: Tensor) -> Result<()> {
    let total = match grads.get(var) {
        Some(existing) => (existing + g)?,
        None => g,
    };
    grads.insert(var, total);
    Ok(())
}

/// What a use's backward needs from its forward: per hidden layer its pre-activation and
/// activation, (B, width).
struct Saved {
    pre: Vec<Vec<f64>>,
    act: Vec<CpuStorage>,
}

/// One evaluation of the network in a tape (the node candle's graph holds).
struct NetUse {
    layers: Arc<Layers>,
    sums: Arc<Mutex<Sums>>,
    saved: Mutex<Option<Saved>>,
}

impl CustomOp2 for NetUse {
    fn name(&self) -> &'static str {
        "dcbf-network"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let l = &*self.layers;
        let (b, h0) = l1.shape().dims2()?;
        let (b2, r) = l2.shape().dims2()?;
        if h0 != l.n_hidden0 || r != l.n_rest || b != b2 {
            return Err(err(format!(
                "prefix is [{b}, {h0}] (need [B, {}]), state inputs are [{b2}, {r}] (need [B, {}])",
                l.n_hidden0, l.n_rest
            )));
        }
        let prefix = f64s(s1)?;
        // `prefix + rest · W₀[:, R..]ᵀ`.
        let (st, off) = (l2.stride(), l2.start_offset());
        let rest = Strided {
            data: f64s(s2)?,
            offset: off,
            rs: st[0],
            cs: st[1],
        };
        let mut pre0 = vec![0.0; b * h0];
        let shape = (b, h0, r);
        if !try_product(
            shape,
            (st[1], 1),
            rest,
            &l.rest_t,
            h0,
            &mut pre0,
            Store::Write,
        )? {
            let rest_t = l.rest_columns()?.transpose(0, 1)?;
            pre0 = into_f64(s2.matmul(&l.first, (1, b, h0, r), l2, &rest_t)?)?;
        }
        let (st, off) = (l1.stride(), l1.start_offset());
        for i in 0..b {
            for j in 0..h0 {
                pre0[i * h0 + j] += prefix[off + i * st[0] + j * st[1]];
            }
        }
        let mut act = vec![l.act(&pre0)];
        let mut pre = vec![pre0];
        let n_dense = l.dense.len();
        for d in &l.dense[..n_dense - 1] {
            let y = d.forward(act.last().expect("a hidden layer"), b)?;
            act.push(l.act(&y));
            pre.push(y);
        }
        let last = act.last().expect("a hidden layer");
        let y = l.dense[n_dense - 1].forward(last, b)?;
        let n_out = l.outputs();
        let out = match &l.head {
            Some(head) => {
                let z = head.forward(last, b)?;
                let n_y = n_out - 1;
                let mut packed = Vec::with_capacity(b * n_out);
                for (row, z) in y.chunks_exact(n_y).zip(z) {
                    packed.extend_from_slice(row);
                    packed.push(z);
                }
                packed
            }
            None => y,
        };
        *self
            .saved
            .lock()
            .map_err(|_| err("a forward pass panicked"))? = Some(Saved { pre, act });
        Ok((CpuStorage::F64(out), Shape::from((b, n_out))))
    }

    fn bwd(
        &self,
        _prefix: &Tensor,
        rest: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let l = &*self.layers;
        let Saved { pre, act } = self
            .saved
            .lock()
            .map_err(|_| err("a forward pass panicked"))?
            .take()
            .ok_or_else(|| err("this evaluation's backward already ran, or its forward did not"))?;
        let (b, n_out, g_out) = values_2d(grad_res)?;
        let n_dense = l.dense.len();
        let n_y = l.dense[n_dense - 1].n_out;
        let mut sums = self
            .sums
            .lock()
            .map_err(|_| err("a backward pass panicked"))?;
        let sums = &mut *sums;
        // Each node's gradient is `0 + Σ` of its consumers' in candle's store.
        let mut g: Vec<f64> = g_out
            .chunks_exact(n_out)
            .flat_map(|row| row[..n_y].iter().map(|v| 0.0 + v))
            .collect();
        for k in (0..n_dense).rev() {
            let x = &act[k];
            let mut gx: Vec<f64> = l.dense[k]
                .backward(x, g, b, &mut sums.dense[k])?
                .into_iter()
                .map(|v| 0.0 + v)
                .collect();
            if k + 1 == n_dense {
                // The head reads the last hidden layer too.
                if let (Some(head), Some(head_sums)) = (&l.head, sums.head.as_mut()) {
                    let gz = g_out
                        .chunks_exact(n_out)
                        .map(|row| 0.0 + row[n_y])
                        .collect();
                    add_into(&mut gx, &head.backward(x, gz, b, head_sums)?);
                }
            }
            g = l.act_grad(&gx, &pre[k], f64s(x)?);
        }
        // `g` is the first layer's pre-activation gradient: the prefix's, and through the
        // state columns of W₀ the state inputs'.
        let mut grad_rest = vec![0.0; b * l.n_rest];
        let shape = (b, l.n_rest, l.n_hidden0);
        let w0 = &f64s(&l.first)?[l.n_prefix..];
        let g_rows = rows(&g, l.n_hidden0);
        let strides = (1, l.n_inputs);
        if !try_product(
            shape,
            strides,
            g_rows,
            w0,
            l.n_inputs,
            &mut grad_rest,
            Store::Write,
        )? {
            let g = CpuStorage::F64(g.clone());
            let g_layout = Layout::contiguous((b, l.n_hidden0));
            let cols = l.rest_columns()?;
            grad_rest =
                into_f64(g.matmul(&l.first, (1, b, l.n_rest, l.n_hidden0), &g_layout, &cols)?)?;
        }
        {
            let (rest_storage, rest_layout) = rest.storage_and_layout();
            let Storage::Cpu(rest_storage) = &*rest_storage else {
                return Err(err("runs on the CPU"));
            };
            let shape = (b, l.n_rest, l.n_hidden0);
            add_weight_grad(&mut sums.rest, rest_storage, rest_layout, &g, shape)?;
        }
        Ok((
            Some(Tensor::from_vec(g, (b, l.n_hidden0), &Device::Cpu)?),
            Some(Tensor::from_vec(grad_rest, (b, l.n_rest), &Device::Cpu)?),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::super::policy_net::{seeded_policy, PolicyNet};
    use super::*;
    use candle_core::DType;
    use candle_nn::VarMap;
    use dcbf_core::policy::{Kind, ModelConfig, Observation, ThetaP};
    use dcbf_core::rng::SplitMix64;

    fn config(activation: Activation, head: bool, observation: Observation) -> ModelConfig {
        let mut c = ModelConfig::default_shape(Kind::Dcbf);
        c.activation = activation;
        c.observation = observation;
        c.layers[0] = 100 + observation.state_dim();
        let n = c.layers[0];
        c.input_mean = (0..n).map(|i| 0.3 * (i as f32).sin() + 1.0).collect();
        c.input_std = (0..n).map(|i| 0.5 + 0.1 * (i % 7) as f32).collect();
        c.output_scale = Some(vec![0.7, 3.5]);
        c.theta_p = if head {
            ThetaP::Head { min: 0.25 }
        } else {
            ThetaP::Fixed { value: 1.0 }
        };
        c
    }

    fn random(rows: usize, cols: usize, lo: f64, hi: f64, rng: &mut SplitMix64) -> Tensor {
        let v: Vec<f64> = (0..rows * cols)
            .map(|_| lo + (hi - lo) * (0.5 + f64::from(rng.uniform(0.5))))
            .collect();
        Tensor::from_vec(v, (rows, cols), &Device::Cpu).unwrap()
    }

    /// A loss over two periods of four chained evaluations each of a batch of `b` (the state
    /// inputs of each evaluation move with the previous one's outputs, as RK4's stages do),
    /// through the graph (`tape` None) or through a tape. Returns the loss and every
    /// variable's gradient.
    fn loss_and_grads(
        net: &PolicyNet,
        varmap: &VarMap,
        tape: Option<&NetTape>,
        (seed, b): (u64, usize),
    ) -> (f64, Vec<(String, Vec<f64>)>) {
        let mut rng = SplitMix64::new(seed);
        let n_rest = net.input_dim() - 100;
        let mut total: Option<Tensor> = None;
        for _period in 0..2 {
            let lidar = random(b, 100, 2.0, 30.0, &mut rng);
            let prefix = net.prefix(&lidar).unwrap();
            let mut rest = random(b, n_rest, -1.0, 2.0, &mut rng);
            for _stage in 0..4 {
                let (y, theta) = match tape {
                    Some(t) => net.forward_taped(t, &prefix, &rest).unwrap(),
                    None => net.forward_with_prefix(&prefix, &rest).unwrap(),
                };
                let w = random(b, 2, -1.0, 1.0, &mut rng);
                let mut term = (&y * &w).unwrap().sum_all().unwrap();
                if let Some(theta) = theta {
                    term = (term + theta.sqr().unwrap().sum_all().unwrap()).unwrap();
                }
                total = Some(match total {
                    None => term,
                    Some(t) => (t + term).unwrap(),
                });
                let step = Tensor::cat(
                    &[
                        &y.affine(0.05, 0.0).unwrap(),
                        &Tensor::zeros((b, n_rest - 2), DType::F64, &Device::Cpu).unwrap(),
                    ],
                    1,
                )
                .unwrap();
                rest = (&rest + step).unwrap();
            }
        }
        let loss = total.unwrap();
        let grads = match tape {
            Some(t) => t.backward(&loss).unwrap(),
            None => loss.backward().unwrap(),
        };
        let data = varmap.data().lock().unwrap();
        let mut names: Vec<&String> = data.keys().collect();
        names.sort();
        let grads = names
            .into_iter()
            .map(|n| {
                let g = grads
                    .get(data[n].as_tensor())
                    .expect("a gradient for every weight");
                (
                    n.clone(),
                    g.flatten_all().unwrap().to_vec1::<f64>().unwrap(),
                )
            })
            .collect();
        (loss.to_scalar::<f64>().unwrap(), grads)
    }

    /// Through candle's matmul (batch 7: most products too small for the FMA kernel) and
    /// through the FMA kernel (batch 20, a training batch: every product of the hidden layers),
    /// the tape is the graph bit for bit.
    #[test]
    fn the_taped_network_is_the_graph_to_the_last_bit() {
        for (activation, b) in [(Activation::Relu, 7), (Activation::Tanh, 7)]
            .into_iter()
            .chain([(Activation::Relu, 20), (Activation::Tanh, 20)])
        {
            for head in [true, false] {
                for observation in [Observation::Paper, Observation::Lane] {
                    let c = config(activation, head, observation);
                    let (varmap, net) = seeded_policy(&c, DType::F64, 5).unwrap();
                    let (loss, grads) = loss_and_grads(&net, &varmap, None, (9, b));
                    let tape = net.tape().unwrap();
                    let (loss_t, grads_t) = loss_and_grads(&net, &varmap, Some(&tape), (9, b));
                    let what = format!(
                        "{activation:?}, batch {b}, head {head}, {}",
                        observation.name()
                    );
                    assert_eq!(loss.to_bits(), loss_t.to_bits(), "{what}: loss");
                    assert_eq!(grads.len(), grads_t.len());
                    for ((name, g), (_, gt)) in grads.iter().zip(&grads_t) {
                        assert!(
                            g.iter().any(|v| *v != 0.0),
                            "{what}: {name} has no gradient"
                        );
                        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                        assert_eq!(bits(g), bits(gt), "{what}: gradient of {name}");
                    }
                }
            }
        }
    }

    #[test]
    fn a_tape_refuses_f32_weights_and_a_second_backward() {
        let c = config(Activation::Relu, true, Observation::Paper);
        let (_, net32) = seeded_policy(&c, DType::F32, 5).unwrap();
        let e = net32.tape().unwrap_err().to_string();
        assert!(e.contains("f64"), "{e}");
        let (_, net) = seeded_policy(&c, DType::F64, 5).unwrap();
        let tape = net.tape().unwrap();
        let lidar = Tensor::ones((3, 100), DType::F64, &Device::Cpu).unwrap();
        let rest = Tensor::ones((3, 4), DType::F64, &Device::Cpu).unwrap();
        let prefix = net.prefix(&lidar).unwrap();
        let (y, _) = net.forward_taped(&tape, &prefix, &rest).unwrap();
        let loss = y.sum_all().unwrap();
        tape.backward(&loss).unwrap();
        let e = tape.backward(&loss).unwrap_err().to_string();
        assert!(e.contains("already"), "{e}");
        // A state input count the network was not built for is a shape error, not a panic.
        let wrong = Tensor::ones((3, 5), DType::F64, &Device::Cpu).unwrap();
        let e = net
            .tape()
            .unwrap()
            .apply(&prefix, &wrong)
            .unwrap_err()
            .to_string();
        assert!(e.contains("state inputs"), "{e}");
    }
}
