//! The trainable synthesized model: the ego's bicycle, the policy πθ and (for the dCBF model)
//! the BarrierNet layer, integrated over each 0.1 s period by a candle-side ODE solver, and the
//! imitation loss of a sequence of periods.
//!
//! The ODE state is `s = (px, py, θ, v, δ, a)`; its right-hand side is
//! `ṡ = (h(x, u), u̇)` with `u̇ = y` (neural ODE) or `u̇ = BarrierNet(x, u, y)` (dCBF), `y =
//! πθ(I, u, θ, v)` — the same right-hand side as `dcbf_core::closed_loop::Synthesized`. The
//! LiDAR block of the first layer is computed once per period (the observation is held).
//!
//! Trainable, besides the weights: the class-K gains `p_i` themselves, projected back onto
//! `p_i ≥ p_i⁰` (the case study's gains) after every update by [`TrainModel::project`], so that
//! a start that meets the guarantee's preconditions for the case-study gains meets them for the
//! trained ones (`ψ1` and `ψ2` only grow with the gains while `ψ1 ≥ 0`); and, in ϑp parameter
//! mode, `ϑp = min + softplus(r)`. (A softplus offset for the gains would start them at the
//! bound where its slope vanishes, and they would never move.)

use candle_core::{DType, Device, Result, Tensor, Var};
use candle_nn::{VarBuilder, VarMap};
use dcbf_core::config::CaseStudy;
use dcbf_core::feasibility::{Feasibility, Gains as LawGains};
use dcbf_core::policy::{Gains, Kind, ModelConfig, ThetaP};
use dcbf_core::safety::Safety;
use dcbf_core::system::Bicycle;

use super::barrier_op::BarrierOp;
use super::net_op::NetTape;
use super::ode::{integrate, OdeStats, Solver};
use super::policy_net::{seed_varmap, PolicyNet};
use super::system_op::SystemOp;

/// Lower bound of ϑp in parameter mode (that of the default head).
pub const THETA_P_MIN: f64 = 0.1;

/// How ϑp is trained.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ThetaMode {
    /// An output of the network (a softplus head on the last hidden layer): ϑp adapts to the
    /// observation.
    Head,
    /// One positive parameter, the same for every observation.
    Param,
    /// The initial value, not trained (the ablation that shows what training ϑp changes).
    Fixed,
}

/// One period of a batch: the held observation and the state at the period's start.
#[derive(Clone, Debug)]
pub struct PeriodInput {
    /// LiDAR distances `[B, R]`.
    pub lidar: Tensor,
    /// `(px, py, θ, v)` `[B, 4]` at the period's start (from the data).
    pub x: Tensor,
    /// The preceding vehicle `(x, y, v)` `[B, 3]` at the period's start.
    pub obstacle: Tensor,
}

/// A batch of sequences of consecutive periods.
#[derive(Clone, Debug)]
pub struct SeqBatch {
    /// One entry per period.
    pub periods: Vec<PeriodInput>,
    /// The expert's control at the first period's start `[B, 2]`.
    pub u0: Tensor,
    /// The expert's control at each period's end `[B, 2]`, one per period.
    pub targets: Vec<Tensor>,
}

/// What the forward pass of a sequence did.
#[derive(Clone, Debug, Default)]
pub struct SeqStats {
    /// One entry per period.
    pub periods: Vec<OdeStats>,
}

impl SeqStats {
    /// Right-hand-side evaluations over the sequence.
    pub fn rhs_evals(&self) -> usize {
        self.periods.iter().map(|p| p.rhs_evals).sum()
    }
}

/// `ln(eˣ − 1)`, the inverse of softplus, for `x > 0`.
pub fn inv_softplus(x: f64) -> f64 {
    if x > 20.0 {
        x
    } else {
        x.exp_m1().ln()
    }
}

/// The trainable model of one kind.
pub struct TrainModel {
    /// The configuration written with the weights: architecture, normalisation, kind, and
    /// (refreshed by [`TrainModel::export_config`]) the trained gains and ϑp.
    pub config: ModelConfig,
    /// The policy's variables (exactly the tensors `dcbf-core` reads).
    pub net_vars: VarMap,
    /// The other trainable scalars: `gains` `[1, 2]` and, in parameter mode, `theta_p.raw`
    /// `[1, 1]` (dCBF only).
    pub extra_vars: VarMap,
    net: PolicyNet,
    gains_var: Option<Var>,
    theta_raw: Option<Var>,
    base_gains: [f64; 2],
    system: SystemOp<Bicycle>,
    barrier: BarrierOp,
    /// The offset of ϑp in parameter mode (the head's is in its configuration).
    theta_min: f64,
    /// The ODE solver of a period.
    pub solver: Solver,
    /// The control period, s.
    pub dt: f64,
    /// Weights of the loss per control: `1 / scale²`, `[1, 2]`.
    loss_weight: Tensor,
    dtype: DType,
}

impl TrainModel {
    /// A model of `config` (whose kind, layers, normalisation and output scale are used; for
    /// the dCBF kind in parameter mode, `config.theta_p` is replaced by the trained constant on
    /// export) with weights seeded by `seed`, in `dtype`.
    ///
    /// `loss_scale` `[2]` divides the control errors in the loss (one typical magnitude per
    /// control). ϑp starts at the configured value (head: its min + softplus of the seeded
    /// head; parameter mode: `initial_theta_p`).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        case: &CaseStudy,
        config: ModelConfig,
        theta_mode: ThetaMode,
        initial_theta_p: f64,
        solver: Solver,
        loss_scale: [f64; 2],
        dtype: DType,
        seed: u64,
    ) -> Result<Self> {
        let safety = Safety {
            feasibility: None,
            ..Safety::default()
        };
        Self::new_for(
            case,
            config,
            theta_mode,
            initial_theta_p,
            solver,
            loss_scale,
            dtype,
            seed,
            safety,
        )
    }

    /// [`Self::new`] trained with the barrier mode and feasibility layer of `safety`. With a
    /// feasibility layer ϑp is kept at or above its floor `ϑ_F` (the head's and the
    /// parameter's offset is `ϑ_F`), where the filter's rows would raise it anyway, so that its
    /// gradient never vanishes there.
    #[allow(clippy::too_many_arguments)]
    pub fn new_for(
        case: &CaseStudy,
        mut config: ModelConfig,
        theta_mode: ThetaMode,
        initial_theta_p: f64,
        solver: Solver,
        loss_scale: [f64; 2],
        dtype: DType,
        seed: u64,
        safety: Safety,
    ) -> Result<Self> {
        let device = Device::Cpu;
        let theta_min = match &safety.feasibility {
            Some(f) => THETA_P_MIN.max(f.certificate.theta_floor),
            None => THETA_P_MIN,
        };
        let initial_theta_p = initial_theta_p.max(theta_min);
        if config.kind == Kind::Dcbf {
            config.theta_p = match theta_mode {
                ThetaMode::Head => ThetaP::Head {
                    min: theta_min as f32,
                },
                ThetaMode::Param | ThetaMode::Fixed => ThetaP::Fixed {
                    value: initial_theta_p as f32,
                },
            };
        }
        let mut net_vars = VarMap::new();
        let net = PolicyNet::new(&config, VarBuilder::from_varmap(&net_vars, dtype, &device))?;
        seed_varmap(&mut net_vars, &config, seed)?;
        let mut extra_vars = VarMap::new();
        let base_gains = case.p;
        let (gains_var, theta_raw) = if config.kind == Kind::Dcbf {
            let vb = VarBuilder::from_varmap(&extra_vars, dtype, &device);
            let _ = vb.get_with_hints((1, 2), "gains", candle_nn::Init::Const(0.0))?;
            let start: Vec<f64> = config
                .gains
                .p
                .iter()
                .zip(base_gains)
                .map(|(&p, b)| p.max(b))
                .collect();
            let theta = if theta_mode == ThetaMode::Param {
                let _ = vb.get_with_hints((1, 1), "theta_p.raw", candle_nn::Init::Const(0.0))?;
                let raw = inv_softplus((initial_theta_p - theta_min).max(1e-3));
                let t = Tensor::from_vec(vec![raw], (1, 1), &device)?.to_dtype(dtype)?;
                extra_vars.set_one("theta_p.raw", &t)?;
                Some(var_of(&extra_vars, "theta_p.raw")?)
            } else {
                None
            };
            let t = Tensor::from_vec(start, (1, 2), &device)?.to_dtype(dtype)?;
            extra_vars.set_one("gains", &t)?;
            (Some(var_of(&extra_vars, "gains")?), theta)
        } else {
            (None, None)
        };
        let loss_weight = Tensor::from_vec(
            loss_scale
                .iter()
                .map(|s| 1.0 / (s * s))
                .collect::<Vec<f64>>(),
            (1, 2),
            &device,
        )?
        .to_dtype(dtype)?;
        Ok(Self {
            config,
            net_vars,
            extra_vars,
            net,
            gains_var,
            theta_raw,
            base_gains,
            system: SystemOp::new(case.bicycle())?,
            barrier: BarrierOp::with_safety(case.clone(), safety),
            theta_min,
            solver,
            dt: case.dt,
            loss_weight,
            dtype,
        })
    }

    /// Every trainable variable with a stable name, in name order: the network's under their
    /// tensor names, then the gains and ϑp under `extra.*`.
    pub fn named_vars(&self) -> Vec<(String, Var)> {
        let mut v: Vec<(String, Var)> = Vec::new();
        for (prefix, map) in [("", &self.net_vars), ("extra.", &self.extra_vars)] {
            let data = map.data().lock().expect("VarMap mutex poisoned");
            let mut names: Vec<&String> = data.keys().collect();
            names.sort();
            v.extend(
                names
                    .into_iter()
                    .map(|n| (format!("{prefix}{n}"), data[n].clone())),
            );
        }
        v
    }

    /// The gains `p` `[1, 2]` (dCBF only).
    fn gains(&self) -> Result<Option<Tensor>> {
        Ok(self.gains_var.as_ref().map(|g| g.as_tensor().clone()))
    }

    /// Projects the gains back onto `p ≥ p⁰` (call after each optimiser step).
    pub fn project(&self) -> Result<()> {
        if let Some(g) = &self.gains_var {
            let base = Tensor::from_vec(self.base_gains.to_vec(), (1, 2), &Device::Cpu)?
                .to_dtype(self.dtype)?;
            g.set(&g.as_tensor().maximum(&base)?)?;
        }
        Ok(())
    }

    /// ϑp in parameter mode `[1, 1]`.
    fn theta_param(&self) -> Result<Option<Tensor>> {
        match &self.theta_raw {
            Some(r) => Ok(Some(
                (super::policy_net::softplus(r.as_tensor())? + self.theta_min)?,
            )),
            None => Ok(None),
        }
    }

    /// ϑp as a constant `[1, 1]`: the trained parameter, or the configuration's fixed value.
    fn theta_constant(&self) -> Result<Option<Tensor>> {
        if let Some(t) = self.theta_param()? {
            return Ok(Some(t));
        }
        match (self.config.kind, self.config.theta_p) {
            (Kind::Dcbf, ThetaP::Fixed { value }) => Ok(Some(
                Tensor::from_vec(vec![f64::from(value)], (1, 1), &Device::Cpu)?
                    .to_dtype(self.dtype)?,
            )),
            _ => Ok(None),
        }
    }

    /// The trained gains and (parameter mode) ϑp, as plain numbers.
    pub fn scalars(&self) -> Result<(Gains, Option<f64>)> {
        let gains = match self.gains()? {
            Some(g) => {
                let v = g.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
                Gains { p: [v[0], v[1]] }
            }
            None => self.config.gains,
        };
        let theta = match self.theta_param()? {
            Some(t) => Some(t.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?[0]),
            None => None,
        };
        Ok((gains, theta))
    }

    /// The configuration to write next to the weights: `self.config` with the trained gains and
    /// ϑp.
    pub fn export_config(&self) -> Result<ModelConfig> {
        let mut c = self.config.clone();
        let (gains, theta) = self.scalars()?;
        c.gains = gains;
        if let Some(t) = theta {
            c.theta_p = ThetaP::Fixed { value: t as f32 };
        }
        if c.kind == Kind::Dcbf {
            c.barrier = Some(self.barrier.safety.barrier.name().to_string());
        }
        Ok(c)
    }

    /// The counters of the BarrierNet layer's forward passes.
    pub fn barrier_counters(&self) -> std::sync::Arc<super::barrier_op::BarrierCounters> {
        self.barrier.counters.clone()
    }

    /// The policy network.
    pub fn net(&self) -> &PolicyNet {
        &self.net
    }

    /// The barrier mode and feasibility layer trained with.
    pub fn safety(&self) -> &Safety {
        &self.barrier.safety
    }

    /// The backup law of each sample for a period starting at `(x, u)` among `obstacle`
    /// `[B, 3]`, as `[B, 2]` (its library index, its target speed): the library's best by
    /// certificate (as [`dcbf_core::feasibility::Feasibility::certify`] chooses at a start),
    /// index `−1` without a feasibility layer. A discrete choice, constant over the period (no
    /// gradient).
    fn laws(&self, x: &Tensor, u: &Tensor, obstacle: &Tensor) -> Result<Tensor> {
        let b = x.dims2()?.0;
        let Some(cfg) = &self.barrier.safety.feasibility else {
            return Tensor::full(-1.0, (b, 2), &Device::Cpu)?.to_dtype(self.dtype);
        };
        let case = &self.barrier.case;
        let (xs, us, os) = (
            x.to_dtype(DType::F64)?.to_vec2::<f64>()?,
            u.to_dtype(DType::F64)?.to_vec2::<f64>()?,
            obstacle.to_dtype(DType::F64)?.to_vec2::<f64>()?,
        );
        let gains = match &self.gains_var {
            Some(g) => {
                let v = g
                    .as_tensor()
                    .to_dtype(DType::F64)?
                    .flatten_all()?
                    .to_vec1::<f64>()?;
                LawGains { p1: v[0], p2: v[1] }
            }
            None => LawGains {
                p1: case.p[0],
                p2: case.p[1],
            },
        };
        let mut out = Vec::with_capacity(b);
        for i in 0..b {
            let o = case.obstacle(os[i][0], os[i][1], os[i][2]);
            let items = self.barrier.safety.barrier.items(case, &[o]);
            let f = Feasibility::new(cfg.clone(), items, case.wheelbase, case.bounds());
            let xa = [xs[i][0], xs[i][1], xs[i][2], xs[i][3]];
            let v = f.certify(&xa, &[us[i][0], us[i][1]], 0.0, gains);
            out.push(v.best as f64);
            out.push(v.law.map_or(0.0, |l| l.v_target));
        }
        Tensor::from_vec(out, (b, 2), &Device::Cpu)?.to_dtype(self.dtype)
    }

    /// Integrates one period from the data's state and the current control `u` `[B, 2]`, the
    /// network evaluated on `tape`; returns the control at the period's end `[B, 2]`.
    pub fn period(
        &self,
        tape: &NetTape,
        input: &PeriodInput,
        u: &Tensor,
        replay: Option<&[f64]>,
    ) -> Result<(Tensor, OdeStats)> {
        let b = u.dims2()?.0;
        let prefix = self.net.prefix(&input.lidar)?;
        let gains = match self.gains()? {
            Some(g) => Some(g.broadcast_as((b, 2))?.contiguous()?),
            None => None,
        };
        let theta_const = match self.theta_constant()? {
            Some(t) => Some(t.broadcast_as((b, 1))?.contiguous()?),
            None => None,
        };
        let obstacle = input.obstacle.to_dtype(self.dtype)?;
        let dtype = self.dtype;
        let laws = if gains.is_some() {
            self.laws(&input.x, u, &input.obstacle)?
        } else {
            Tensor::full(-1.0, (b, 2), &Device::Cpu)?.to_dtype(dtype)?
        };
        // The observation's state inputs after `δ, a`: `θ, v` (the paper's) or `py, θ, v`, one
        // contiguous run of `x`'s columns, as `Observation::inputs` gives them to the core.
        let columns = self.config.observation.state_columns();
        let (state_first, state_len) = (columns[0], columns.len());
        let mut rhs = |tau: f64, s: &Tensor| -> Result<Tensor> {
            let x = s.narrow(1, 0, 4)?;
            let u = s.narrow(1, 4, 2)?;
            let xdot = self.system.apply(&x, &u)?;
            let rest = Tensor::cat(&[&u, &x.narrow(1, state_first, state_len)?], 1)?;
            let (y, theta_head) = self.net.forward_taped(tape, &prefix, &rest)?;
            let udot = match &gains {
                None => y,
                Some(g) => {
                    let theta = match (&theta_head, &theta_const) {
                        (Some(t), _) => t.clone(),
                        (None, Some(t)) => t.clone(),
                        (None, None) => candle_core::bail!("dCBF model without a ϑp"),
                    };
                    let t = Tensor::full(tau, (b, 1), &Device::Cpu)?.to_dtype(dtype)?;
                    let problem = Tensor::cat(&[&x, &u, g, &theta, &obstacle, &t, &laws], 1)?;
                    self.barrier.apply(&y, &problem)?
                }
            };
            Tensor::cat(&[&xdot, &udot], 1)
        };
        let s0 = Tensor::cat(&[&input.x.to_dtype(dtype)?, &u.to_dtype(dtype)?], 1)?;
        let (s1, stats) = integrate(&mut rhs, &s0, self.dt, &self.solver, replay)?;
        Ok((s1.narrow(1, 4, 2)?, stats))
    }

    /// The imitation loss of a batch: the mean over periods, samples and controls of
    /// `((u_pred − u_expert) / scale)²` at each period's end, with the control carried from
    /// period to period and the state reset to the data's at each period's start.
    /// `replay` holds each period's accepted steps (gradient checks). The loss's gradient is
    /// the returned tape's [`NetTape::backward`] (of the loss or of a multiple of it).
    pub fn sequence_loss(
        &self,
        batch: &SeqBatch,
        replay: Option<&[Vec<f64>]>,
    ) -> Result<(Tensor, SeqStats, NetTape)> {
        let mut u = batch.u0.to_dtype(self.dtype)?;
        let mut total: Option<Tensor> = None;
        let mut stats = SeqStats::default();
        let tape = self.net.tape()?;
        for (k, (input, target)) in batch.periods.iter().zip(&batch.targets).enumerate() {
            let steps = replay.map(|r| r[k].as_slice());
            let (u_end, st) = self.period(&tape, input, &u, steps)?;
            stats.periods.push(st);
            let diff = (&u_end - target.to_dtype(self.dtype)?)?;
            let term = diff.sqr()?.broadcast_mul(&self.loss_weight)?.mean_all()?;
            total = Some(match total {
                None => term,
                Some(t) => (t + term)?,
            });
            u = u_end;
        }
        let n = batch.periods.len().max(1) as f64;
        match total {
            Some(t) => Ok(((t / n)?, stats, tape)),
            None => candle_core::bail!("empty sequence"),
        }
    }
}

impl std::fmt::Debug for TrainModel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TrainModel")
            .field("kind", &self.config.kind)
            .field("layers", &self.config.layers)
            .field("solver", &self.solver)
            .field("dtype", &self.dtype)
            .finish_non_exhaustive()
    }
}

fn var_of(map: &VarMap, name: &str) -> Result<Var> {
    let data = map.data().lock().expect("VarMap mutex poisoned");
    data.get(name)
        .cloned()
        .ok_or_else(|| candle_core::Error::Msg(format!("no variable `{name}`")))
}

#[cfg(test)]
mod tests {
    use super::*;
    use dcbf_core::integrator::Dopri5Options;
    use dcbf_core::rng::SplitMix64;

    /// A batch of `b` sequences of `periods` periods near (`close`) or far from the obstacle,
    /// with seeded LiDAR-like inputs.
    fn batch(b: usize, periods: usize, close: bool, seed: u64) -> SeqBatch {
        let mut rng = SplitMix64::new(seed);
        let mut r = |lo: f64, hi: f64| lo + (hi - lo) * f64::from(rng.uniform(0.5) + 0.5);
        let starts: Vec<([f64; 4], [f64; 3], [f64; 2])> = (0..b)
            .map(|_| {
                let gap = if close {
                    r(-24.0, -19.0)
                } else {
                    r(-90.0, -70.0)
                };
                let ox = r(20.0, 60.0);
                (
                    [ox + gap, r(-0.5, 0.5), r(-0.05, 0.05), r(17.0, 22.0)],
                    [ox, 0.0, r(9.0, 11.0)],
                    [r(-0.05, 0.05), r(-1.0, 1.0)],
                )
            })
            .collect();
        let dev = Device::Cpu;
        let mut out = SeqBatch {
            periods: Vec::new(),
            u0: Tensor::from_vec(
                starts.iter().flat_map(|s| s.2).collect::<Vec<_>>(),
                (b, 2),
                &dev,
            )
            .unwrap(),
            targets: Vec::new(),
        };
        for k in 0..periods {
            let t = 0.1 * k as f64;
            let x: Vec<f64> = starts
                .iter()
                .flat_map(|s| [s.0[0] + s.0[3] * t, s.0[1], s.0[2], s.0[3]])
                .collect();
            let obs: Vec<f64> = starts
                .iter()
                .flat_map(|s| [s.1[0] + s.1[2] * t, 0.0, s.1[2]])
                .collect();
            let lidar: Vec<f64> = (0..b * 100).map(|_| r(5.0, 30.0)).collect();
            let target: Vec<f64> = (0..b).flat_map(|_| [r(-0.1, 0.1), r(-2.0, 2.0)]).collect();
            out.periods.push(PeriodInput {
                lidar: Tensor::from_vec(lidar, (b, 100), &dev).unwrap(),
                x: Tensor::from_vec(x, (b, 4), &dev).unwrap(),
                obstacle: Tensor::from_vec(obs, (b, 3), &dev).unwrap(),
            });
            out.targets
                .push(Tensor::from_vec(target, (b, 2), &dev).unwrap());
        }
        out
    }

    fn model(kind: Kind, mode: ThetaMode, solver: Solver, scale: [f32; 2]) -> TrainModel {
        let mut config = ModelConfig::default_shape(kind);
        config.input_mean = vec![15.0; 104];
        config.input_std = vec![8.0; 104];
        config.output_scale = Some(scale.to_vec());
        TrainModel::new(
            &CaseStudy::default(),
            config,
            mode,
            1.5,
            solver,
            [0.1, 1.0],
            DType::F64,
            11,
        )
        .unwrap()
    }

    fn nudge(var: &Var, idx: usize, delta: f64) {
        let mut v = var.flatten_all().unwrap().to_vec1::<f64>().unwrap();
        v[idx] += delta;
        let t = Tensor::from_vec(v, var.shape(), &Device::Cpu).unwrap();
        var.set(&t).unwrap();
    }

    /// Checks d(loss)/d(entry) against central differences with the step sequence held fixed,
    /// for the entry of largest gradient of each named variable (a dead ReLU unit would make
    /// a fixed pick vacuous), to `rel` relative; returns (safety-active samples, solved samples)
    /// of the forward.
    fn check(m: &TrainModel, b: &SeqBatch, picks: &[&str], rel: f64) -> (usize, usize) {
        m.barrier.counters.take();
        let (loss, stats, tape) = m.sequence_loss(b, None).unwrap();
        let (solved, active, _) = m.barrier.counters.take();
        let grads = tape.backward(&loss).unwrap();
        let steps: Vec<Vec<f64>> = stats.periods.iter().map(|p| p.steps.clone()).collect();
        let lookup = |name: &str| -> Var {
            var_of(&m.net_vars, name)
                .or_else(|_| var_of(&m.extra_vars, name))
                .unwrap()
        };
        for &name in picks {
            let var = lookup(name);
            let all = grads
                .get(&var)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f64>()
                .unwrap();
            let (idx, g) = all
                .iter()
                .copied()
                .enumerate()
                .max_by(|a, b| a.1.abs().total_cmp(&b.1.abs()))
                .unwrap();
            let h = 1e-6;
            let f = |d: f64| {
                nudge(&var, idx, d);
                let l = m
                    .sequence_loss(b, Some(&steps))
                    .unwrap()
                    .0
                    .to_scalar::<f64>()
                    .unwrap();
                nudge(&var, idx, -d);
                l
            };
            let fd = (f(h) - f(-h)) / (2.0 * h);
            let tol = rel * fd.abs().max(g.abs()) + 1e-9;
            eprintln!("{name}[{idx}]: autograd {g:e}, central {fd:e}");
            assert!(
                (fd - g).abs() <= tol,
                "{name}[{idx}]: autograd {g:e}, central {fd:e}"
            );
            assert!(
                g != 0.0,
                "{name}[{idx}] has no gradient: pick another entry"
            );
        }
        (active, solved)
    }

    fn solvers() -> [Solver; 2] {
        [
            Solver::Rk4 { substeps: 1 },
            Solver::Dopri5(Dopri5Options::default()),
        ]
    }

    #[test]
    fn dcbf_sequence_gradient_matches_central_differences_qp_active() {
        for solver in solvers() {
            for (mode, theta) in [
                (ThetaMode::Param, "theta_p.raw"),
                (ThetaMode::Head, "theta_head.weight"),
            ] {
                let m = model(Kind::Dcbf, mode, solver, [3.0, 40.0]);
                let b = batch(4, 3, true, 5);
                let picks = ["l0.weight", "l2.weight", "l4.bias", theta, "gains"];
                let (active, solved) = check(&m, &b, &picks, 1e-6);
                eprintln!("{solver:?} {mode:?}: dCBF row active in {active} of {solved} solves");
                assert!(
                    active > solved / 10,
                    "{active} of {solved}: the test must exercise the QP"
                );
            }
        }
    }

    /// The whole sequence loss with the feasibility rows (and in footprint mode the corner rows)
    /// in the QP, the backup law chosen per period at its start: the same check.
    fn feasibility_gradient(barrier: dcbf_core::hocbf::BarrierMode) {
        let solver = Solver::Rk4 { substeps: 1 };
        let mut config = ModelConfig::default_shape(Kind::Dcbf);
        config.input_mean = vec![15.0; 104];
        config.input_std = vec![8.0; 104];
        config.output_scale = Some(vec![3.0, 40.0]);
        let safety = Safety {
            barrier,
            ..Safety::default()
        };
        let m = TrainModel::new_for(
            &CaseStudy::default(),
            config,
            ThetaMode::Head,
            1.5,
            solver,
            [0.1, 1.0],
            DType::F64,
            11,
            safety,
        )
        .unwrap();
        let b = batch(4, 3, true, 5);
        let picks = ["l0.weight", "l4.bias", "theta_head.weight", "gains"];
        let (active, solved) = check(&m, &b, &picks, 1e-6);
        eprintln!("{barrier:?}: dCBF rows active in {active} of {solved} solves");
        assert!(active > 0, "the test must exercise the QP");
    }

    #[test]
    fn dcbf_sequence_gradient_with_feasibility_rows() {
        feasibility_gradient(dcbf_core::hocbf::BarrierMode::Disk);
    }

    /// The footprint's four corner rows with the feasibility rows: some stage evaluations of
    /// this batch relax the QP at a degenerate optimum of the slack's LP (see
    /// `barrier_op::tests::relaxed_certificate_sample_gradient_matches_central_differences`).
    #[test]
    fn dcbf_sequence_gradient_with_footprint_and_feasibility_rows() {
        feasibility_gradient(dcbf_core::hocbf::BarrierMode::Footprint);
    }

    #[test]
    fn dcbf_sequence_gradient_matches_central_differences_qp_inactive_head_mode() {
        for solver in solvers() {
            let m = model(Kind::Dcbf, ThetaMode::Head, solver, [0.05, 0.5]);
            let b = batch(3, 3, false, 6);
            let picks = ["l0.weight", "l3.weight", "l4.bias"];
            let (active, _) = check(&m, &b, &picks, 1e-6);
            assert_eq!(
                active, 0,
                "far from the obstacle the dCBF row must be inactive"
            );
        }
    }

    #[test]
    fn node_sequence_gradient_matches_central_differences() {
        for solver in solvers() {
            let m = model(Kind::Node, ThetaMode::Head, solver, [0.2, 2.0]);
            let b = batch(3, 4, true, 7);
            check(&m, &b, &["l0.weight", "l1.bias", "l4.weight"], 1e-6);
        }
    }
}
