//! RMSprop (Tieleman & Hinton 2012), with PyTorch's `torch.optim.RMSprop` update and defaults:
//! `v ← α v + (1 − α) g²`, `θ ← θ − lr · g / (√v + ε)`, `α = 0.99`, `ε = 1e-8`, `v₀ = 0`.
//! (candle-nn ships SGD and AdamW only.)

use candle_core::backprop::GradStore;
use candle_core::{DType, Result, Tensor, Var};

/// The optimiser state over a fixed list of variables.
#[derive(Debug)]
pub struct RmsProp {
    vars: Vec<Var>,
    square_avg: Vec<Tensor>,
    /// Learning rate, one per variable.
    pub lr: Vec<f64>,
    /// Smoothing constant α.
    pub alpha: f64,
    /// ε added to the denominator.
    pub eps: f64,
}

impl RmsProp {
    /// RMSprop over `vars` with learning rate `lr` (for each; change one through
    /// [`RmsProp::lr`]) and PyTorch's defaults otherwise.
    pub fn new(vars: Vec<Var>, lr: f64) -> Result<Self> {
        let square_avg = vars
            .iter()
            .map(|v| v.as_tensor().zeros_like())
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            lr: vec![lr; vars.len()],
            vars,
            square_avg,
            alpha: 0.99,
            eps: 1e-8,
        })
    }

    /// The running averages of `g²`, one per variable, in order (for checkpoints).
    pub fn state(&self) -> &[Tensor] {
        &self.square_avg
    }

    /// Replaces the running averages (from a checkpoint); shapes must match.
    pub fn set_state(&mut self, state: Vec<Tensor>) -> Result<()> {
        if state.len() != self.vars.len() {
            candle_core::bail!(
                "optimiser state has {} tensors for {} variables",
                state.len(),
                self.vars.len()
            );
        }
        for (i, (s, v)) in state.iter().zip(&self.vars).enumerate() {
            if s.dims() != v.dims() {
                candle_core::bail!(
                    "optimiser state {i} has shape {:?}, its variable {:?}",
                    s.dims(),
                    v.dims()
                );
            }
        }
        self.square_avg = state
            .into_iter()
            .zip(&self.vars)
            .map(|(s, v)| s.to_dtype(v.dtype()))
            .collect::<Result<Vec<_>>>()?;
        Ok(())
    }

    /// The gradient of each variable, summed over `stores` (the parts of a batch computed
    /// apart); `None` for a variable no store has.
    pub fn gradients(&self, stores: &[GradStore]) -> Result<Vec<Option<Tensor>>> {
        self.vars
            .iter()
            .map(|v| {
                let mut acc: Option<Tensor> = None;
                for g in stores.iter().filter_map(|s| s.get(v)) {
                    acc = Some(match acc {
                        None => g.clone(),
                        Some(a) => (a + g)?,
                    });
                }
                Ok(acc)
            })
            .collect()
    }

    /// `‖g‖₂` over the gradients (non-finite if any entry is).
    pub fn grad_norm(grads: &[Option<Tensor>]) -> Result<f64> {
        let mut sum = 0.0;
        for g in grads.iter().flatten() {
            sum += g
                .sqr()?
                .sum_all()?
                .to_dtype(candle_core::DType::F64)?
                .to_scalar::<f64>()?;
        }
        Ok(sum.sqrt())
    }

    /// One update from `grads` (one entry per variable, as [`RmsProp::gradients`] gives);
    /// variables without a gradient are left alone.
    pub fn step(&mut self, grads: &[Option<Tensor>]) -> Result<()> {
        if grads.len() != self.vars.len() {
            candle_core::bail!(
                "{} gradients for {} variables",
                grads.len(),
                self.vars.len()
            );
        }
        let values = |t: &Tensor| -> Result<Vec<f64>> {
            if t.dtype() != DType::F64 {
                candle_core::bail!("RMSprop updates f64 variables, got {:?}", t.dtype());
            }
            t.flatten_all()?.to_vec1::<f64>()
        };
        let (alpha, eps) = (self.alpha, self.eps);
        let vars = self.vars.iter().zip(&self.lr);
        for (((v, &lr), sq), g) in vars.zip(self.square_avg.iter_mut()).zip(grads) {
            if let Some(g) = g {
                if g.dims() != v.dims() {
                    candle_core::bail!("a gradient of shape {:?} for {:?}", g.dims(), v.dims());
                }
                let (mut w, mut s, g) = (values(v.as_tensor())?, values(sq)?, values(g)?);
                // Element by element what the tensor expressions `s·α + g²·(1 − α)`,
                // `√s + ε`, `g / · · lr` and `w − ·` compute (candle's `t * c` is `t·c + 0`).
                for ((w, s), g) in w.iter_mut().zip(&mut s).zip(&g) {
                    *s = (*s * alpha + 0.0) + ((g * g) * (1.0 - alpha) + 0.0);
                    let denom = s.sqrt() * 1.0 + eps;
                    *w -= (g / denom) * lr + 0.0;
                }
                v.set(&Tensor::from_vec(w, v.shape(), v.device())?)?;
                *sq = Tensor::from_vec(s, v.shape(), v.device())?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn matches_the_hand_computed_update() {
        let v = Var::from_vec(vec![1.0f64, -2.0], 2, &Device::Cpu).unwrap();
        let mut opt = RmsProp::new(vec![v.clone()], 0.01).unwrap();
        // loss = Σ θ² → g = 2θ
        for _ in 0..2 {
            let loss = v.as_tensor().sqr().unwrap().sum_all().unwrap();
            let g = opt.gradients(&[loss.backward().unwrap()]).unwrap();
            opt.step(&g).unwrap();
        }
        // by hand: step 1: g=(2,-4), v=(0.04,0.16), θ=(1-0.01*2/0.2, -2+0.01*4/0.4) = (0.9, -1.9)
        // step 2: g=(1.8,-3.8), v=0.99v+0.01g²
        let mut th = [1.0f64, -2.0];
        let mut sq = [0.0f64; 2];
        for _ in 0..2 {
            for i in 0..2 {
                let g = 2.0 * th[i];
                sq[i] = 0.99 * sq[i] + 0.01 * g * g;
                th[i] -= 0.01 * g / (sq[i].sqrt() + 1e-8);
            }
        }
        let got = v.as_tensor().to_vec1::<f64>().unwrap();
        assert!((got[0] - th[0]).abs() < 1e-12 && (got[1] - th[1]).abs() < 1e-12);
    }

    #[test]
    fn each_variable_steps_at_its_own_rate() {
        // From v₀ = 0 the first step is lr · g / (√((1 − α) g²) + ε) ≈ 10 · lr, whatever g.
        let a = Var::from_vec(vec![1.0f64, -3.0], 2, &Device::Cpu).unwrap();
        let b = Var::from_vec(vec![1.0f64, -3.0], 2, &Device::Cpu).unwrap();
        let mut opt = RmsProp::new(vec![a.clone(), b.clone()], 1e-3).unwrap();
        opt.lr[1] = 3e-2;
        let loss = (a.as_tensor().sqr().unwrap().sum_all().unwrap()
            + b.as_tensor().sqr().unwrap().sum_all().unwrap())
        .unwrap();
        let g = opt.gradients(&[loss.backward().unwrap()]).unwrap();
        opt.step(&g).unwrap();
        for (var, lr) in [(&a, 1e-3), (&b, 3e-2)] {
            let got = var.as_tensor().to_vec1::<f64>().unwrap();
            for (x, x0) in got.iter().zip([1.0f64, -3.0]) {
                let step = x0 - x;
                assert!(
                    (step - 10.0 * lr * x0.signum()).abs() < 1e-6 * lr,
                    "lr {lr}: moved {step}"
                );
            }
        }
    }
}
