//! Placement of output samples and the interpolants between step ends.

/// The output grid `t0, t0 + dt, t0 + 2dt, …` (computed as `t0 + k·dt`),
/// closed by a sample exactly at `t1`; grid points within `1e-9·dt` of `t1`
/// are merged into that final sample.
#[derive(Debug, Clone)]
pub(crate) struct Sampler {
    t0: f64,
    t1: f64,
    dt: f64,
    next: u64,
    active: bool,
}

impl Sampler {
    /// `dt = None` disables sampling; `dt` must be finite and > 0.
    pub(crate) fn new(t0: f64, t1: f64, dt: Option<f64>) -> Self {
        Self {
            t0,
            t1,
            dt: dt.unwrap_or(1.0),
            next: 0,
            active: dt.is_some(),
        }
    }

    /// The next grid point still to be emitted before the final sample.
    fn next_time(&self) -> Option<f64> {
        if !self.active {
            return None;
        }
        let ts = self.t0 + self.next as f64 * self.dt;
        (ts < self.t1 - 1e-9 * self.dt).then_some(ts)
    }

    /// Emits the sample at `t0` (unless it is merged into the one at `t1`).
    pub(crate) fn start(&mut self, y: &[f64], sample: &mut dyn FnMut(f64, &[f64])) {
        if let Some(ts) = self.next_time() {
            sample(ts, y);
            self.next += 1;
        }
    }

    /// Whether a sample lies strictly before `t_new` (and after the end of
    /// the previous step), i.e. whether the step ending at `t_new` needs
    /// its interpolant.
    pub(crate) fn needs_between(&self, t_new: f64) -> bool {
        matches!(self.next_time(), Some(ts) if ts < t_new)
    }

    /// Emits the samples of the step `[t_old, t_new]`: exactly `y_new` at
    /// `t_new`, `interp(θ, out)` with `θ = (ts − t_old)/(t_new − t_old)`
    /// strictly inside.
    pub(crate) fn emit_step(
        &mut self,
        t_old: f64,
        t_new: f64,
        y_new: &[f64],
        out: &mut [f64],
        sample: &mut dyn FnMut(f64, &[f64]),
        mut interp: impl FnMut(f64, &mut [f64]),
    ) {
        while let Some(ts) = self.next_time() {
            if ts > t_new {
                break;
            }
            if ts == t_new {
                sample(ts, y_new);
            } else {
                interp((ts - t_old) / (t_new - t_old), out);
                sample(ts, out);
            }
            self.next += 1;
        }
    }

    /// Emits the final sample at `t1`.
    pub(crate) fn finish(&self, y: &[f64], sample: &mut dyn FnMut(f64, &[f64])) {
        if self.active {
            sample(self.t1, y);
        }
    }
}

/// Cubic Hermite interpolation on a step of length `h` from `(y0, f0)` to
/// `(y1, f1)` at `θ ∈ [0, 1]` (HNW I, §II.6); 3rd-order accurate,
/// so its error is `O(h⁴)`, matching 4th-order methods' global error.
pub(crate) fn hermite(
    y0: &[f64],
    f0: &[f64],
    y1: &[f64],
    f1: &[f64],
    h: f64,
    theta: f64,
    out: &mut [f64],
) {
    let t2 = theta * theta;
    let t3 = t2 * theta;
    let h00 = 2.0 * t3 - 3.0 * t2 + 1.0;
    let h10 = (t3 - 2.0 * t2 + theta) * h;
    let h01 = 3.0 * t2 - 2.0 * t3;
    let h11 = (t3 - t2) * h;
    for i in 0..out.len() {
        out[i] = h00 * y0[i] + h10 * f0[i] + h01 * y1[i] + h11 * f1[i];
    }
}

/// Linear interpolation from `y0` to `y1` at `θ ∈ [0, 1]`.
pub(crate) fn linear(y0: &[f64], y1: &[f64], theta: f64, out: &mut [f64]) {
    for ((o, a), b) in out.iter_mut().zip(y0).zip(y1) {
        *o = a + theta * (b - a);
    }
}
