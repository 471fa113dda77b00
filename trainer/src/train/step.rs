//! One optimiser step: the batch's loss through the model, its gradient, RMSprop.

use super::*;

/// The loss of a batch given as parts (each part's loss weighted by its share of the
/// samples) and, with `grad`, each part's gradients; the parts run on their own threads.
pub(super) fn batch_loss(
    model: &TrainModel,
    parts: &[SeqBatch],
    grad: bool,
) -> candle_core::Result<(f64, Vec<candle_core::backprop::GradStore>, usize)> {
    let total: usize = parts.iter().map(|p| p.u0.dims()[0]).sum();
    let run = |b: &SeqBatch| -> candle_core::Result<(f64, Option<candle_core::backprop::GradStore>, usize)> {
        let (loss, stats, tape) = model.sequence_loss(b, None)?;
        let loss = (loss * (b.u0.dims()[0] as f64 / total as f64))?;
        let value = loss.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        let grads = if grad { Some(tape.backward(&loss)?) } else { None };
        Ok((value, grads, stats.rhs_evals()))
    };
    let results: Vec<candle_core::Result<_>> = if parts.len() == 1 {
        vec![run(&parts[0])]
    } else {
        std::thread::scope(|s| {
            let handles: Vec<_> = parts.iter().map(|b| s.spawn(move || run(b))).collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or_else(|_| candle_core::bail!("a training thread panicked"))
                })
                .collect()
        })
    };
    let (mut loss, mut stores, mut evals) = (0.0, Vec::new(), 0);
    for r in results {
        let (l, g, e) = r?;
        loss += l;
        stores.extend(g);
        evals += e;
    }
    Ok((loss, stores, evals))
}

/// What one training step did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepReport {
    /// The batch's loss before the update.
    pub loss: f64,
    /// `‖∇loss‖₂` over every trainable variable.
    pub grad_norm: f64,
    /// Right-hand-side evaluations of the forward pass.
    pub rhs_evals: usize,
    /// Whether the optimiser stepped (not when the loss or the gradient is non-finite).
    pub updated: bool,
}

/// A model with its optimiser and the batch layout: one training step at a time.
#[derive(Debug)]
pub struct Trainer {
    /// The model being trained.
    pub model: TrainModel,
    pub(super) opt: RmsProp,
    opt_lr: f64,
    /// The optimiser's variables' names, in its order.
    pub(super) names: Vec<String>,
    threads: usize,
    seq: usize,
    rays: usize,
    range: f64,
}

impl Trainer {
    /// A trainer of `model` with RMSprop at `lr`, batches split over `threads`, sequences of
    /// `seq` periods of `rays`-ray scans of range `range`.
    pub fn new(
        model: TrainModel,
        lr: f64,
        threads: usize,
        seq: usize,
        rays: usize,
        range: f64,
    ) -> anyhow::Result<Self> {
        let named = model.named_vars();
        let names = named.iter().map(|(n, _)| n.clone()).collect();
        let opt = RmsProp::new(named.into_iter().map(|(_, v)| v).collect(), lr)?;
        Ok(Self {
            model,
            opt,
            opt_lr: lr,
            names,
            threads: threads.max(1),
            seq,
            rays,
            range,
        })
    }

    /// From now on only the dCBF's own parameters are trained (the gains, ϑp's head or
    /// constant); the policy network's layers stay as they are.
    pub fn freeze_policy(&mut self) -> anyhow::Result<()> {
        let keep: Vec<(String, Var)> = self
            .model
            .named_vars()
            .into_iter()
            .filter(|(n, _)| n.starts_with("extra.") || n.starts_with("theta_head."))
            .collect();
        if keep.is_empty() {
            bail!("the model has no dCBF parameters to train");
        }
        self.names = keep.iter().map(|(n, _)| n.clone()).collect();
        self.opt = RmsProp::new(keep.into_iter().map(|(_, v)| v).collect(), self.opt_lr)?;
        Ok(())
    }

    /// Trains the variable `name` (as [`TrainModel::named_vars`] names it) at learning rate
    /// `lr`; the others keep theirs.
    pub fn set_lr(&mut self, name: &str, lr: f64) -> anyhow::Result<()> {
        match self.names.iter().position(|n| n == name) {
            Some(i) => {
                self.opt.lr[i] = lr;
                Ok(())
            }
            None => bail!("no trained variable `{name}`"),
        }
    }

    fn parts(
        &self,
        episodes: &[&dataset::EpisodeData],
        picks: &[(usize, usize, f64)],
        rng: &mut SimRng,
    ) -> candle_core::Result<Vec<SeqBatch>> {
        split(picks, self.threads)
            .into_iter()
            .map(|p| gather(episodes, p, self.seq, self.rays, self.range, rng))
            .collect()
    }

    /// One step on the sequences `picks` (`(episode, first period, noise level)`): forward,
    /// backward, and the RMSprop update if loss and gradient are finite.
    pub fn step(
        &mut self,
        episodes: &[&dataset::EpisodeData],
        picks: &[(usize, usize, f64)],
        rng: &mut SimRng,
    ) -> anyhow::Result<StepReport> {
        let parts = self.parts(episodes, picks, rng)?;
        let (loss, stores, rhs_evals) = batch_loss(&self.model, &parts, true)?;
        let grads = self.opt.gradients(&stores)?;
        let grad_norm = RmsProp::grad_norm(&grads)?;
        let updated = loss.is_finite() && grad_norm.is_finite();
        if updated {
            self.opt.step(&grads)?;
            self.model.project()?;
        }
        Ok(StepReport {
            loss,
            grad_norm,
            rhs_evals,
            updated,
        })
    }

    /// The loss of every non-overlapping window of `episodes`, noise-free (validation).
    pub fn loss(&self, episodes: &[&dataset::EpisodeData]) -> anyhow::Result<f64> {
        let mut picks = Vec::new();
        for (e, ep) in episodes.iter().enumerate() {
            let mut s = 0;
            while s + self.seq <= ep.steps() {
                picks.push((e, s, 0.0));
                s += self.seq;
            }
        }
        let parts = self.parts(episodes, &picks, &mut SimRng::new(0))?;
        Ok(batch_loss(&self.model, &parts, false)?.0)
    }
}

#[cfg(test)]
pub(in crate::train) mod tests {
    use super::*;
    use crate::model::ode::Solver;
    use crate::model::synthesized::ThetaMode;
    use dcbf_core::config::CaseStudy;
    use dcbf_core::policy::{Kind, ModelConfig};

    /// A dCBF trainer of the default shape at `lr` 1e-3 (the train module's tests share it).
    pub(in crate::train) fn test_trainer() -> Trainer {
        let model = TrainModel::new(
            &CaseStudy::default(),
            ModelConfig::default_shape(Kind::Dcbf),
            ThetaMode::Head,
            1.5,
            Solver::Rk4 { substeps: 1 },
            [0.1, 1.0],
            DType::F64,
            3,
        )
        .unwrap();
        Trainer::new(model, 1e-3, 1, 10, 100, 30.0).unwrap()
    }

    #[test]
    fn a_variable_can_train_at_its_own_rate() {
        let mut t = test_trainer();
        t.set_lr("extra.gains", 0.05).unwrap();
        for (name, lr) in t.names.iter().zip(&t.opt.lr) {
            let want = if name == "extra.gains" { 0.05 } else { 1e-3 };
            assert_eq!(*lr, want, "{name}");
        }
        let e = t.set_lr("extra.nothing", 0.05).unwrap_err().to_string();
        assert!(e.contains("extra.nothing"), "{e}");
    }
}
