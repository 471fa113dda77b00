//! The dynamics `ẋ = h(x, u)` of a [`ControlSystem`] as a batched, differentiable candle op.
//!
//! Forward: `dcbf_core`'s `h` in `f64`, per sample. Backward: the same `h` on forward-mode dual
//! numbers seeded with the unit directions of `(x, u)` gives the exact Jacobian, and the op
//! returns `Jₓᵀ g` and `J_uᵀ g`. The dynamics are written once, in `dcbf-core`.
//!
//! Dtypes: computation is f64; each output or gradient has the dtype of the tensor it belongs
//! to. CPU only.

use candle_core::{CpuStorage, CustomOp2, Layout, Result, Shape, Tensor};
use dcbf_core::system::ControlSystem;
use num_dual::DualSVec64;

use super::barrier_op::{read_2d, tensor_2d};

/// Largest `nx + nu` the backward pass handles (the width of its dual numbers).
pub const MAX_VARS: usize = 8;

type D = DualSVec64<MAX_VARS>;

/// `ẋ = h(x, u)` of `system` for a batch: `x` `[B, nx]`, `u` `[B, nu]` → `[B, nx]`.
#[derive(Clone, Debug)]
pub struct SystemOp<S> {
    /// The system.
    pub system: S,
}

/// A 2-D tensor's values with `cols` columns, row-major, as f64.
fn values(t: &Tensor, cols: usize, what: &str) -> Result<(usize, Vec<f64>)> {
    let (b, c, v) = tensor_2d(t, &format!("system op: {what}"))?;
    if c != cols {
        candle_core::bail!("system op: {what} is [{b}, {c}], need [B, {cols}]");
    }
    Ok((b, v))
}

impl<S: ControlSystem + Clone + Send + Sync + 'static> SystemOp<S> {
    /// The op for `system`; `nx + nu` must not exceed [`MAX_VARS`].
    pub fn new(system: S) -> Result<Self> {
        if system.nx() + system.nu() > MAX_VARS {
            candle_core::bail!(
                "system op: nx + nu = {} exceeds {MAX_VARS}",
                system.nx() + system.nu()
            );
        }
        Ok(Self { system })
    }

    /// `ẋ` `[B, nx]`, differentiable with respect to `x` and `u`.
    pub fn apply(&self, x: &Tensor, u: &Tensor) -> Result<Tensor> {
        x.apply_op2(u, self.clone())
    }
}

impl<S: ControlSystem + Clone + Send + Sync + 'static> CustomOp2 for SystemOp<S> {
    fn name(&self) -> &'static str {
        "dcbf-system"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (nx, nu) = (self.system.nx(), self.system.nu());
        let (b, c1) = l1.shape().dims2()?;
        let (b2, c2) = l2.shape().dims2()?;
        if c1 != nx || c2 != nu || b != b2 {
            candle_core::bail!(
                "system op: x is [{b}, {c1}] (need [B, {nx}]), u is [{b2}, {c2}] (need [B, {nu}])"
            );
        }
        let (_, _, x) = read_2d(s1, l1, "system op x")?;
        let (_, _, u) = read_2d(s2, l2, "system op u")?;
        let mut out = vec![0.0; b * nx];
        for i in 0..b {
            self.system.h(
                &x[i * nx..(i + 1) * nx],
                &u[i * nu..(i + 1) * nu],
                &mut out[i * nx..(i + 1) * nx],
            );
        }
        let storage = match s1 {
            CpuStorage::F32(_) => CpuStorage::F32(out.iter().map(|&v| v as f32).collect()),
            _ => CpuStorage::F64(out),
        };
        Ok((storage, Shape::from((b, nx))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        u: &Tensor,
        _res: &Tensor,
        grad_res: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let (nx, nu) = (self.system.nx(), self.system.nu());
        let (b, xv) = values(x, nx, "x")?;
        let (_, uv) = values(u, nu, "u")?;
        let (_, gv) = values(grad_res, nx, "gradient")?;
        let mut dx = vec![0.0; b * nx];
        let mut du = vec![0.0; b * nu];
        let mut xd = vec![D::from_re(0.0); nx];
        let mut ud = vec![D::from_re(0.0); nu];
        let mut out = vec![D::from_re(0.0); nx];
        for i in 0..b {
            for j in 0..nx {
                xd[j] = D::from_re(xv[i * nx + j]).derivative(j);
            }
            for j in 0..nu {
                ud[j] = D::from_re(uv[i * nu + j]).derivative(nx + j);
            }
            self.system.h(&xd, &ud, &mut out);
            for (r, o) in out.iter().enumerate() {
                let g = gv[i * nx + r];
                if let Some(eps) = o.eps.0.as_ref() {
                    for j in 0..nx {
                        dx[i * nx + j] += g * eps[j];
                    }
                    for j in 0..nu {
                        du[i * nu + j] += g * eps[nx + j];
                    }
                }
            }
        }
        let dx = Tensor::from_vec(dx, (b, nx), x.device())?.to_dtype(x.dtype())?;
        let du = Tensor::from_vec(du, (b, nu), u.device())?.to_dtype(u.dtype())?;
        Ok((Some(dx), Some(du)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};
    use dcbf_core::system::Bicycle;

    #[test]
    fn bicycle_gradient_matches_central_differences() {
        let op = SystemOp::new(Bicycle { wheelbase: 2.5 }).unwrap();
        let dev = Device::Cpu;
        let x0 = vec![1.0, -0.5, 0.2, 18.0, 3.0, 0.1, -0.3, 12.0];
        let u0 = vec![0.3, -1.5, -0.2, 2.0];
        let w = vec![0.7, -1.1, 0.4, 0.25, -0.6, 1.3, 0.9, -0.2];
        let loss = |x: &[f64], u: &[f64]| -> f64 {
            let xt = Tensor::from_vec(x.to_vec(), (2, 4), &dev).unwrap();
            let ut = Tensor::from_vec(u.to_vec(), (2, 2), &dev).unwrap();
            let f = op.apply(&xt, &ut).unwrap().flatten_all().unwrap();
            let f = f.to_vec1::<f64>().unwrap();
            f.iter().zip(&w).map(|(a, b)| a * b).sum()
        };
        let xv = Var::from_vec(x0.clone(), (2, 4), &dev).unwrap();
        let uv = Var::from_vec(u0.clone(), (2, 2), &dev).unwrap();
        let wt = Tensor::from_vec(w.clone(), (2, 4), &dev).unwrap();
        let l = (op.apply(xv.as_tensor(), uv.as_tensor()).unwrap() * wt)
            .unwrap()
            .sum_all()
            .unwrap();
        let grads = l.backward().unwrap();
        let gx = grads
            .get(&xv)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        let gu = grads
            .get(&uv)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1::<f64>()
            .unwrap();
        let h = 1e-6;
        for j in 0..8 {
            let (mut p, mut m) = (x0.clone(), x0.clone());
            p[j] += h;
            m[j] -= h;
            let fd = (loss(&p, &u0) - loss(&m, &u0)) / (2.0 * h);
            assert!(
                (fd - gx[j]).abs() < 1e-6 * (1.0 + fd.abs()),
                "x{j}: {fd} vs {}",
                gx[j]
            );
        }
        for j in 0..4 {
            let (mut p, mut m) = (u0.clone(), u0.clone());
            p[j] += h;
            m[j] -= h;
            let fd = (loss(&x0, &p) - loss(&x0, &m)) / (2.0 * h);
            assert!(
                (fd - gu[j]).abs() < 1e-6 * (1.0 + fd.abs()),
                "u{j}: {fd} vs {}",
                gu[j]
            );
        }
    }

    #[test]
    fn wrong_shapes_are_errors() {
        let op = SystemOp::new(Bicycle { wheelbase: 2.5 }).unwrap();
        let x = Tensor::zeros((3, 3), DType::F64, &Device::Cpu).unwrap();
        let u = Tensor::zeros((3, 2), DType::F64, &Device::Cpu).unwrap();
        let e = op.apply(&x, &u).unwrap_err().to_string();
        assert!(e.contains("need [B, 4]"), "{e}");
    }
}
