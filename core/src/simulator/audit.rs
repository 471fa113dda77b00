//! The audit of every 0.01 s sample: `b`, and the filter's QP solved afresh at the sampled state.

use super::*;

impl Simulation {
    /// Audits the pending samples of the last period (`b`, and the filter's status, slack and
    /// active rows at each sampled state, with the period's observation).
    pub fn record(&mut self) -> Result<(), SimError> {
        let raw = std::mem::take(&mut self.raw);
        let disks = self.disks();
        for (t, z) in &raw {
            let sample = self.audit(&disks, *t, z)?;
            self.samples.push(sample);
        }
        Ok(())
    }

    /// The audit of the current state at the current time against the scene as it is now, with
    /// the coming period's observation (cast now if it was not yet, as [`Self::sense`]): what
    /// the filter answers right after a live change, before the next period runs. Changes
    /// nothing that the trajectory depends on (the QP is solved from scratch at every call).
    pub fn audit_now(&mut self) -> Result<Sample, SimError> {
        self.sense()?;
        let disks = self.disks();
        let z: [f64; 6] = std::array::from_fn(|i| self.stepper.state()[i]);
        self.audit(&disks, self.time(), &z)
    }

    fn disks(&self) -> Vec<DiskBarrier> {
        self.obstacles
            .iter()
            .map(|o| self.cfg.case.disk(*o))
            .collect()
    }

    /// `b`, and for the dCBF the filter's status, slack and active rows, at `z` and `t`.
    fn audit(&mut self, disks: &[DiskBarrier], t: f64, z: &[f64; 6]) -> Result<Sample, SimError> {
        let mut y = [0.0; 2];
        let (x, u) = z.split_at(4);
        let b = disks
            .iter()
            .map(|d| d.b(x, &t))
            .fold(f64::INFINITY, f64::min);
        let (mut relaxed, mut slack, mut active) = (false, 0.0, 0u32);
        if self.cfg.controller == Controller::Dcbf {
            self.reference.y(t, x, u, &mut y);
            if let Some(tp) = self.reference.theta_p() {
                self.filter.params.theta_p = tp;
            }
            self.filter
                .filter(x, u, t, &y)
                .map_err(|error| SimError::Episode(EpisodeError::Filter { t, error }))?;
            let s = &self.filter.solution;
            if let QpStatus::Relaxed { slack: sl } = s.status {
                relaxed = true;
                slack = sl;
            }
            active = s
                .active
                .iter()
                .enumerate()
                .filter(|(_, &a)| a)
                .fold(0, |m, (i, _)| m | (1u32 << i.min(31)));
            if self.views_kept > 0 {
                if self.views.len() == self.views_kept {
                    self.views.pop_front();
                }
                self.views.push_back((t, self.filter.view()));
            }
        }
        let (ox, oy) = self.obstacles[0].centre_at(t);
        let b_items = self
            .filter
            .rows
            .items
            .iter()
            .map(|it| it.b(x, t))
            .fold(f64::INFINITY, f64::min);
        Ok(Sample {
            t,
            x: [x[0], x[1], x[2], x[3]],
            u: [u[0], u[1]],
            obstacle: [ox, oy],
            b,
            b_items,
            relaxed,
            slack,
            active,
        })
    }

    /// Keeps the filter's whole QP ([`QpView`]) at each of the last `n` audited samples (the
    /// recorded ones and [`Self::audit_now`]'s), for a caller that shows it; `0` (the default)
    /// keeps none. Only the dCBF controller has a QP.
    pub fn keep_qp_views(&mut self, n: usize) {
        self.views_kept = n;
        while self.views.len() > n {
            self.views.pop_front();
        }
    }

    /// The kept QP of the last audited sample at or before `t` (see [`Self::keep_qp_views`]),
    /// with its time.
    pub fn qp_view_at(&self, t: f64) -> Option<(f64, &QpView)> {
        self.views
            .iter()
            .rev()
            .find(|(ts, _)| *ts <= t + 1e-9)
            .map(|(ts, v)| (*ts, v))
    }

    /// `min_k b_k(x, t)` over the disks of the current obstacles: the barrier of a state at a
    /// time against the scene as it is now (after a [`Self::move_obstacle`] it differs from the
    /// recorded samples' `b`).
    pub fn barrier_at(&self, x: &[f64], t: f64) -> f64 {
        self.obstacles
            .iter()
            .map(|o| self.cfg.case.disk(*o).b(x, &t))
            .fold(f64::INFINITY, f64::min)
    }
}
