//! Explicit Runge–Kutta integration of a batched ODE on candle tensors, differentiable through
//! every stage.
//!
//! The tableaus and DOPRI5's step-size controller are `dcbf_core`'s ([`Tableau`],
//! [`Dopri5Control`]): the stages are candle tensors, so autograd sees every one of them, while
//! the step sizes are chosen from their values exactly as `dcbf_core`'s integrator chooses them
//! (step sizes are not differentiated, as in torchdiffeq's direct backpropagation). The batch is
//! integrated as one system (one error norm over every component, torchdiffeq's convention), so
//! every sample takes the same steps.

use candle_core::{DType, Result, Tensor};
use dcbf_core::integrator::{Dopri5Control, Dopri5Options, StepDecision, Tableau};

/// The ODE solver of a training period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Solver {
    /// Classical RK4 with `substeps` equal steps per period.
    Rk4 {
        /// Steps per period, ≥ 1.
        substeps: usize,
    },
    /// Adaptive Dormand–Prince 5(4) with these options.
    Dopri5(Dopri5Options),
}

impl Solver {
    /// The name written into `model.json`: `rk4` or `dopri5`.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Rk4 { .. } => "rk4",
            Self::Dopri5(_) => "dopri5",
        }
    }
}

/// What one integration did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct OdeStats {
    /// Right-hand-side evaluations.
    pub rhs_evals: usize,
    /// Accepted step sizes, in order.
    pub steps: Vec<f64>,
    /// Rejected steps.
    pub rejected: usize,
}

fn flat(t: &Tensor) -> Result<Vec<f64>> {
    t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()
}

/// `base + Σ coef_j · k_j` over the non-zero coefficients.
fn combine(base: &Tensor, terms: &[(f64, &Tensor)]) -> Result<Tensor> {
    let mut acc = base.clone();
    for &(c, k) in terms {
        if c != 0.0 {
            acc = (acc + k.affine(c, 0.0)?)?;
        }
    }
    Ok(acc)
}

/// One explicit RK step of `tab` from `(τ, y)` with `f0 = f(τ, y)`: returns the stages 2…s
/// and `y_new`.
fn rk_step<F>(
    tab: &Tableau,
    rhs: &mut F,
    stats: &mut OdeStats,
    tau: f64,
    h: f64,
    y: &Tensor,
    f0: &Tensor,
) -> Result<(Vec<Tensor>, Tensor)>
where
    F: FnMut(f64, &Tensor) -> Result<Tensor>,
{
    let mut k: Vec<Tensor> = Vec::with_capacity(tab.stages());
    k.push(f0.clone());
    let mut last_arg = y.clone();
    for s in 1..tab.stages() {
        let terms: Vec<(f64, &Tensor)> = tab.a[s]
            .iter()
            .enumerate()
            .map(|(j, &a)| (h * a, &k[j]))
            .collect();
        let arg = combine(y, &terms)?;
        let ks = rhs(tau + tab.c[s] * h, &arg)?;
        stats.rhs_evals += 1;
        last_arg = arg;
        k.push(ks);
    }
    let y_new = if tab.fsal {
        last_arg
    } else {
        let terms: Vec<(f64, &Tensor)> = tab
            .b
            .iter()
            .enumerate()
            .map(|(j, &b)| (h * b, &k[j]))
            .collect();
        combine(y, &terms)?
    };
    k.remove(0);
    Ok((k, y_new))
}

/// Integrates `y' = f(τ, y)` from `τ = 0` to `τ = span` from `y0` and returns `y(span)`.
///
/// `rhs(τ, y)` gets the time since the start. With `replay`, DOPRI5 takes exactly those
/// accepted steps (no error control, no initial-step probe): the computation whose derivative
/// autograd gives, used by gradient checks to hold the step sequence fixed.
pub fn integrate<F>(
    rhs: &mut F,
    y0: &Tensor,
    span: f64,
    solver: &Solver,
    replay: Option<&[f64]>,
) -> Result<(Tensor, OdeStats)>
where
    F: FnMut(f64, &Tensor) -> Result<Tensor>,
{
    let mut stats = OdeStats::default();
    let mut y = y0.clone();
    match solver {
        Solver::Rk4 { substeps } => {
            if *substeps == 0 {
                candle_core::bail!("rk4 needs at least one step per period");
            }
            let tab = Tableau::rk4();
            let h = span / *substeps as f64;
            for i in 0..*substeps {
                let tau = i as f64 * h;
                let f0 = rhs(tau, &y)?;
                stats.rhs_evals += 1;
                let (_, y_new) = rk_step(&tab, rhs, &mut stats, tau, h, &y, &f0)?;
                y = y_new;
                stats.steps.push(h);
            }
        }
        Solver::Dopri5(options) => {
            let tab = Tableau::dopri5();
            let mut f0 = rhs(0.0, &y)?;
            stats.rhs_evals += 1;
            if let Some(steps) = replay {
                let mut tau = 0.0;
                for &h in steps {
                    let (k, y_new) = rk_step(&tab, rhs, &mut stats, tau, h, &y, &f0)?;
                    y = y_new;
                    f0 = k[5].clone();
                    tau += h;
                    stats.steps.push(h);
                }
                return Ok((y, stats));
            }
            let mut control = Dopri5Control::new(options, 0.0, span);
            let mut yv = flat(&y)?;
            let mut f0v = flat(&f0)?;
            if control.needs_initial_step() {
                let h0 = control.initial_probe(&yv, &f0v);
                let probe = (&y + f0.affine(h0, 0.0)?)?;
                let f1 = flat(&rhs(h0, &probe)?)?;
                stats.rhs_evals += 1;
                control.set_initial_step(h0, &yv, &f0v, &f1);
            }
            loop {
                let (tau, h) = control
                    .next_step()
                    .map_err(|e| candle_core::Error::Msg(format!("dopri5: {e}")))?;
                let (k, y_new) = rk_step(&tab, rhs, &mut stats, tau, h, &y, &f0)?;
                let y_new_v = flat(&y_new)?;
                let mut kv = Vec::with_capacity(6 * yv.len());
                for ki in &k {
                    kv.extend(flat(ki)?);
                }
                let err = control.error_norm(h, &yv, &y_new_v, &f0v, &kv);
                if !err.is_finite() {
                    candle_core::bail!("dopri5: non-finite state or error estimate at τ = {tau}");
                }
                match control
                    .decide(err)
                    .map_err(|e| candle_core::Error::Msg(format!("dopri5: {e}")))?
                {
                    StepDecision::Accept { last, .. } => {
                        stats.steps.push(h);
                        y = y_new;
                        yv = y_new_v;
                        f0v = kv[5 * yv.len()..].to_vec();
                        f0 = k[5].clone();
                        if last {
                            break;
                        }
                    }
                    StepDecision::Reject => stats.rejected += 1,
                }
            }
        }
    }
    Ok((y, stats))
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    /// y' = −λ y + sin(τ) per component, differentiable in λ.
    fn run(solver: &Solver, lam: &Var, replay: Option<&[f64]>) -> (Tensor, OdeStats) {
        let y0 = Tensor::from_vec(vec![1.0, -0.5, 2.0], (1, 3), &Device::Cpu).unwrap();
        let mut rhs = |tau: f64, y: &Tensor| -> Result<Tensor> {
            let lin = y.broadcast_mul(lam.as_tensor())?.neg()?;
            lin + tau.sin()
        };
        integrate(&mut rhs, &y0, 1.0, solver, replay).unwrap()
    }

    fn exact(lam: f64, y0: f64) -> f64 {
        // y = (y0 − c) e^{−λτ} + (λ sin τ − cos τ)/(1+λ²), c = −1/(1+λ²)
        let c = -1.0 / (1.0 + lam * lam);
        let t: f64 = 1.0;
        (y0 - c) * (-lam * t).exp() + (lam * t.sin() - t.cos()) / (1.0 + lam * lam)
    }

    fn max_error(solver: &Solver) -> f64 {
        let lam = Var::from_vec(vec![1.5, 0.5, 3.0], (1, 3), &Device::Cpu).unwrap();
        let (y, stats) = run(solver, &lam, None);
        assert!((stats.steps.iter().sum::<f64>() - 1.0).abs() < 1e-12);
        let y = y.flatten_all().unwrap().to_vec1::<f64>().unwrap();
        [(1.5, 1.0), (0.5, -0.5), (3.0, 2.0)]
            .iter()
            .enumerate()
            .map(|(i, (l, y0))| (y[i] - exact(*l, *y0)).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn rk4_converges_with_order_four() {
        let e10 = max_error(&Solver::Rk4 { substeps: 10 });
        let e20 = max_error(&Solver::Rk4 { substeps: 20 });
        let order = (e10 / e20).log2();
        assert!(
            (3.8..4.2).contains(&order),
            "observed order {order} ({e10:e}, {e20:e})"
        );
    }

    #[test]
    fn dopri5_meets_its_tolerance() {
        let options = Dopri5Options {
            rtol: 1e-8,
            atol: 1e-10,
            ..Default::default()
        };
        let e = max_error(&Solver::Dopri5(options));
        assert!(e < 1e-7, "error {e:e}");
    }

    #[test]
    fn gradient_through_the_stages_matches_central_differences() {
        let options = Dopri5Options {
            rtol: 1e-5,
            atol: 1e-7,
            ..Default::default()
        };
        for solver in [Solver::Rk4 { substeps: 3 }, Solver::Dopri5(options)] {
            let lam0 = vec![1.5, 0.5, 3.0];
            let lam = Var::from_vec(lam0.clone(), (1, 3), &Device::Cpu).unwrap();
            let (y, stats) = run(&solver, &lam, None);
            let grads = y.sum_all().unwrap().backward().unwrap();
            let g = grads
                .get(&lam)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f64>()
                .unwrap();
            let steps = stats.steps.clone();
            for j in 0..3 {
                let f = |d: f64| {
                    let mut l = lam0.clone();
                    l[j] += d;
                    let v = Var::from_vec(l, (1, 3), &Device::Cpu).unwrap();
                    run(&solver, &v, Some(&steps))
                        .0
                        .sum_all()
                        .unwrap()
                        .to_scalar::<f64>()
                        .unwrap()
                };
                let fd = (f(1e-6) - f(-1e-6)) / 2e-6;
                assert!(
                    (fd - g[j]).abs() < 1e-7,
                    "{solver:?} λ{j}: {fd} vs {}",
                    g[j]
                );
            }
        }
    }
}
