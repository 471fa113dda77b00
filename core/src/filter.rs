//! The dCBF safety filter (BarrierNet, paper eq. (8)):
//!
//! `u̇* = argmin ½|ŷ − y|²_H  s.t.  a_k · ŷ + c_k ≥ 0 (one row per barrier),
//!  ŷ + k(u − u_min) ≥ 0,  −ŷ + k(u_max − u) ≥ 0`.
//!
//! The dCBF rows come from a [`RowSource`], the QP from [`crate::qp`]. Infeasible problems are
//! answered with the relaxed solution (minimum slack on the dCBF rows, control bounds kept) and a
//! status that says so; with the feasibility layer, the relaxed answer keeps the dCBF rows exact
//! when they and the bound rows are feasible, and loosens the certificate's rows alone.

use crate::feasibility::{Feasibility, Gains};
use crate::hocbf::{check_vec, DcbfRow, HocbfError, HocbfParams, RowSource};
use crate::qp::{DenseQp, QpError, QpProblem, QpSolution, QpSolver, QpStatus, RowKind};
use thiserror::Error;

/// Why the filter could not produce a control rate.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum FilterError {
    /// Bad input to the HOCBF chain.
    #[error("HOCBF chain: {0}")]
    Hocbf(HocbfError),
    /// Bad input to, or failure of, the QP.
    #[error("QP: {0}")]
    Qp(QpError),
    /// The reference has the wrong length or is not finite.
    #[error("reference y: expected {expected} finite numbers, got {got:?}")]
    Reference {
        /// Controls of the system.
        expected: usize,
        /// What was given.
        got: Vec<f64>,
    },
    /// The control bounds do not have one entry per control.
    #[error(
        "control bounds: lower has {lower} and upper {upper} entries, expected {expected} (one per control)"
    )]
    Bounds {
        /// Entries of the lower bound.
        lower: usize,
        /// Entries of the upper bound.
        upper: usize,
        /// Controls of the system.
        expected: usize,
    },
}

// The variants print their cause themselves, so they do not also expose it as `source` (an
// error chain would print it twice).
impl From<HocbfError> for FilterError {
    fn from(e: HocbfError) -> Self {
        Self::Hocbf(e)
    }
}

impl From<QpError> for FilterError {
    fn from(e: QpError) -> Self {
        Self::Qp(e)
    }
}

/// The bicycle's `(x, u)` as arrays for the feasibility layer, checked.
fn bicycle_point(x: &[f64], u: &[f64], t: f64) -> Result<([f64; 4], [f64; 2]), FilterError> {
    check_vec("x", x, 4)?;
    check_vec("u", u, 2)?;
    check_vec("t", &[t], 1)?;
    Ok(([x[0], x[1], x[2], x[3]], [u[0], u[1]]))
}

/// Box bounds `u_min ≤ u ≤ u_max` enforced as first-order CBFs on `u` with gain `k`.
///
/// The CBF rows keep `u` inside the box shrunk on each side by `margin` times its half-width:
/// in exact arithmetic `u` then never reaches the bounds, and the margin absorbs the
/// integrator's error (with dopri5 at rtol 1e-4 an erratic reference at full rate carried `u`
/// up to 6.3e-4 past an untightened bound; the soak measures what remains).
#[derive(Clone, Debug, PartialEq)]
pub struct ControlBounds {
    /// `u_min`, one per control.
    pub lower: Vec<f64>,
    /// `u_max`, one per control.
    pub upper: Vec<f64>,
    /// `k > 0`, 1/s.
    pub gain: f64,
    /// Tightening of the CBF rows, a fraction of each half-width in `[0, 0.5)`.
    pub margin: f64,
}

impl ControlBounds {
    /// The box the CBF rows enforce: `(lower + m, upper − m)` per control, `m = margin ·
    /// (upper − lower) / 2`.
    pub fn enforced(&self, i: usize) -> (f64, f64) {
        let m = self.margin * 0.5 * (self.upper[i] - self.lower[i]);
        (self.lower[i] + m, self.upper[i] - m)
    }

    /// Appends the bound rows in the form `G ŷ ≤ h` for controls `u`: per control `i`, first
    /// `ŷ_i ≤ k (u_max,i − u_i)`, then `−ŷ_i ≤ k (u_i − u_min,i)` (the enforced box), each row
    /// `u.len()` entries of `g`. The filter and the trainer's BarrierNet layer both build their
    /// rows here.
    pub fn append_rows(&self, u: &[f64], g: &mut Vec<f64>, h: &mut Vec<f64>) {
        let nu = u.len();
        for (i, &ui) in u.iter().enumerate() {
            let (lo, hi) = self.enforced(i);
            for (sign, rhs) in [(1.0, self.gain * (hi - ui)), (-1.0, self.gain * (ui - lo))] {
                g.extend((0..nu).map(|j| if j == i { sign } else { 0.0 }));
                h.push(rhs);
            }
        }
    }

    /// Adds to `du` (one entry per control) what the bound rows' right-hand sides pass back to
    /// `u`, given `dh` = `∂L/∂h` of the `2 · du.len()` rows [`Self::append_rows`] wrote:
    /// `∂h/∂u_i = −k` for the upper row and `+k` for the lower one (`G` does not depend on `u`).
    pub fn add_rhs_gradient(&self, dh: &[f64], du: &mut [f64]) {
        for (i, d) in du.iter_mut().enumerate() {
            *d += self.gain * (dh[2 * i + 1] - dh[2 * i]);
        }
    }

    /// How far `u` lies outside the box (0 inside).
    pub fn violation(&self, u: &[f64]) -> f64 {
        u.iter()
            .zip(self.lower.iter().zip(&self.upper))
            .map(|(&v, (&lo, &hi))| (lo - v).max(v - hi).max(0.0))
            .fold(0.0, f64::max)
    }
}

/// Appends the rows every dCBF layer starts with, at `(x, u, t)`: per item `k` of `rows`, its
/// dCBF row `a_k · ŷ + c_k ≥ 0` as `−a_k · ŷ ≤ c_k` ([`RowKind::Safety`]), written into
/// `items[k]` too; then the bound rows of `bounds` ([`RowKind::Hard`]). The deployed filter
/// ([`DcbfFilter::filter`]) and the trainer's BarrierNet layer both build their QP here.
#[allow(clippy::too_many_arguments)]
pub fn append_dcbf_and_bound_rows<R: RowSource>(
    rows: &R,
    params: &HocbfParams,
    bounds: &ControlBounds,
    x: &[f64],
    u: &[f64],
    t: f64,
    items: &mut Vec<DcbfRow>,
    g: &mut Vec<f64>,
    h: &mut Vec<f64>,
    kinds: &mut Vec<RowKind>,
) -> Result<(), HocbfError> {
    let nb = rows.n_rows();
    items.resize(nb, DcbfRow::default());
    for (k, row) in items.iter_mut().enumerate() {
        rows.row(k, params, x, u, t, row)?;
        g.extend(row.a.iter().map(|a| -a));
        h.push(row.c);
        kinds.push(RowKind::Safety);
    }
    bounds.append_rows(u, g, h);
    kinds.extend((0..2 * u.len()).map(|_| RowKind::Hard));
    Ok(())
}

/// The safety filter: dCBF rows plus control-bound rows (plus, with [`Self::feasibility`], the
/// certificate rows that keep the QP feasible), solved by the exact dense QP.
///
/// Rows, in order: one dCBF row per item of the row source, the four bound rows (`δ ≤, δ ≥,
/// a ≤, a ≥`), then the feasibility rows.
#[derive(Clone, Debug)]
pub struct DcbfFilter<R> {
    /// Where the dCBF rows come from.
    pub rows: R,
    /// The control bounds.
    pub bounds: ControlBounds,
    /// The chain's gains.
    pub params: HocbfParams,
    /// Diagonal of `H` (one per control).
    pub weights: Vec<f64>,
    qp: DenseQp,
    g: Vec<f64>,
    h: Vec<f64>,
    kinds: Vec<RowKind>,
    /// The dCBF rows of the last call (one per barrier).
    pub last_rows: Vec<DcbfRow>,
    /// The QP solution of the last call.
    pub solution: QpSolution,
    /// The feasibility layer (for the bicycle: 4 states, 2 controls): a backup law chosen at each
    /// [`Self::begin_period`] and its certificate's rows; with it the dCBF rows use
    /// `max(ϑp, ϑ_F)`.
    pub feasibility: Option<Feasibility>,
    /// The feasibility rows of the last call.
    pub feasibility_rows: usize,
    row_params: HocbfParams,
    fallback: QpSolution,
    last_y: Vec<f64>,
}

impl<R: RowSource> DcbfFilter<R> {
    /// A filter over `rows` with unit weights.
    ///
    /// ```
    /// use dcbf_core::barrier::QuadrotorBarrier;
    /// use dcbf_core::filter::{ControlBounds, DcbfFilter};
    /// use dcbf_core::hocbf::{GenericHocbf, HocbfParams};
    /// use dcbf_core::qp::QpStatus;
    /// use dcbf_core::system::PlanarQuadrotor;
    ///
    /// let quad = PlanarQuadrotor::default();
    /// let chain = GenericHocbf::new(quad, QuadrotorBarrier::floor_and_tilt(0.0, 0.5));
    /// let bounds = ControlBounds {
    ///     lower: vec![200.0; 2],  // rotor speeds, rad/s
    ///     upper: vec![1000.0; 2],
    ///     gain: 10.0,             // 1/s
    ///     margin: 0.002,
    /// };
    /// let mut filter = DcbfFilter::new(chain, bounds, HocbfParams::new(vec![1.0, 2.0], 2.0));
    /// // 1.2 m up, sinking at 0.5 m/s; the reference cuts both rotors at 3000 rad/s².
    /// let (x, u) = ([0.0, 1.2, 0.0, 0.0, -0.5, 0.0], [quad.hover_speed(); 2]);
    /// filter.filter(&x, &u, 0.0, &[-3000.0, -3000.0])?;
    /// let udot = &filter.solution.yhat;
    /// assert_eq!(filter.solution.status, QpStatus::Solved);
    /// // The floor's row lets them slow down at only about 29 rad/s² ...
    /// assert!(udot.iter().all(|&d| (d + 28.6).abs() < 0.1), "{udot:?}");
    /// // ... and every dCBF row a · u̇ + c ≥ 0 holds.
    /// assert!(filter.last_rows.iter().all(|r| r.psi_next(udot) >= -1e-9));
    /// # Ok::<(), dcbf_core::filter::FilterError>(())
    /// ```
    pub fn new(rows: R, bounds: ControlBounds, params: HocbfParams) -> Self {
        let nu = rows.nu();
        Self {
            rows,
            bounds,
            params,
            weights: vec![1.0; nu],
            qp: DenseQp::new(),
            g: Vec::new(),
            h: Vec::new(),
            kinds: Vec::new(),
            last_rows: Vec::new(),
            solution: QpSolution::default(),
            feasibility: None,
            feasibility_rows: 0,
            row_params: HocbfParams::new(Vec::new(), 1.0),
            fallback: QpSolution::default(),
            last_y: Vec::new(),
        }
    }

    /// With the feasibility layer `f`.
    pub fn with_feasibility(mut self, f: Feasibility) -> Self {
        self.feasibility = Some(f);
        self
    }

    fn gains(&self) -> Gains {
        let p = &self.params.p;
        Gains {
            p1: p.first().copied().unwrap_or(0.0),
            p2: p.get(1).copied().unwrap_or(0.0),
        }
    }

    /// Starts a control period at `(x, u, t)`: the feasibility layer chooses its backup law
    /// (nothing to do without one).
    pub fn begin_period(&mut self, x: &[f64], u: &[f64], t: f64) -> Result<(), FilterError> {
        let gains = self.gains();
        let Some(f) = self.feasibility.as_mut() else {
            return Ok(());
        };
        let (xa, ua) = bicycle_point(x, u, t)?;
        self.params.validate()?;
        f.begin_period(&xa, &ua, t, gains);
        Ok(())
    }

    /// Filters the reference `y` at `(x, u, t)`; the result is in [`Self::solution`] (`yhat` is
    /// `u̇*`, `status` says whether the dCBF rows had to be relaxed). `x`, `u` and `y` of the wrong
    /// length or not finite, and bounds without one entry per control, are typed errors.
    ///
    /// ```
    /// # use dcbf_core::barrier::QuadrotorBarrier;
    /// # use dcbf_core::filter::{ControlBounds, DcbfFilter, FilterError};
    /// # use dcbf_core::hocbf::{GenericHocbf, HocbfParams};
    /// # use dcbf_core::system::PlanarQuadrotor;
    /// # let quad = PlanarQuadrotor::default();
    /// # let chain = GenericHocbf::new(quad, QuadrotorBarrier::floor_and_tilt(0.0, 0.5));
    /// # let bounds = ControlBounds {
    /// #     lower: vec![200.0; 2],
    /// #     upper: vec![1000.0; 2],
    /// #     gain: 10.0,
    /// #     margin: 0.002,
    /// # };
    /// let mut filter = DcbfFilter::new(chain, bounds, HocbfParams::new(vec![1.0, 2.0], 2.0));
    /// let (x, u) = ([0.0, 1.2, 0.0, 0.0, -0.5, 0.0], [quad.hover_speed(); 2]);
    /// // A reference the filter lets through unchanged: every row holds with room.
    /// filter.filter(&x, &u, 0.0, &[10.0, 10.0])?;
    /// assert_eq!(filter.solution.yhat, [10.0, 10.0]);
    /// // One rate for two controls is a typed error, not a panic.
    /// let err = filter.filter(&x, &u, 0.0, &[1.0]).unwrap_err();
    /// assert!(matches!(err, FilterError::Reference { expected: 2, .. }));
    /// # Ok::<(), FilterError>(())
    /// ```
    pub fn filter(&mut self, x: &[f64], u: &[f64], t: f64, y: &[f64]) -> Result<(), FilterError> {
        let nu = self.rows.nu();
        if y.len() != nu || y.iter().any(|v| !v.is_finite()) {
            return Err(FilterError::Reference {
                expected: nu,
                got: y.to_vec(),
            });
        }
        // Checked here too, not only by the row source: with no barrier no row is asked for.
        check_vec("x", x, self.rows.nx())?;
        check_vec("u", u, nu)?;
        let (lower, upper) = (self.bounds.lower.len(), self.bounds.upper.len());
        if lower != nu || upper != nu {
            return Err(FilterError::Bounds {
                lower,
                upper,
                expected: nu,
            });
        }
        self.g.clear();
        self.h.clear();
        self.kinds.clear();
        self.row_params.clone_from(&self.params);
        if let Some(f) = &self.feasibility {
            let floor = f.config.certificate.theta_floor;
            self.row_params.theta_p = self.row_params.theta_p.max(floor);
        }
        append_dcbf_and_bound_rows(
            &self.rows,
            &self.row_params,
            &self.bounds,
            x,
            &u[..nu],
            t,
            &mut self.last_rows,
            &mut self.g,
            &mut self.h,
            &mut self.kinds,
        )?;
        self.feasibility_rows = 0;
        let gains = self.gains();
        if let Some(f) = self.feasibility.as_mut() {
            let (xa, ua) = bicycle_point(x, u, t)?;
            let l = f.wheelbase;
            let xdot = [
                xa[3] * libm::cos(xa[2]),
                xa[3] * libm::sin(xa[2]),
                xa[3] * libm::tan(ua[0]) / l,
                ua[1],
            ];
            let n = f.append_rows(&xa, &ua, &xdot, t, gains, &mut self.g, &mut self.h);
            self.kinds.extend((0..n).map(|_| RowKind::Safety));
            self.feasibility_rows = n;
        }
        self.last_y.clear();
        self.last_y.extend_from_slice(y);
        let problem = QpProblem {
            weights: &self.weights,
            y,
            g: &self.g,
            h: &self.h,
            kinds: &self.kinds,
        };
        self.qp.solve(&problem, &mut self.solution)?;
        if self.feasibility_rows > 0 && self.solution.status != QpStatus::Solved {
            self.fall_back(y)?;
        }
        Ok(())
    }

    /// After a relaxed solve with feasibility rows: [`fall_back_keeping_barriers`].
    fn fall_back(&mut self, y: &[f64]) -> Result<(), FilterError> {
        let nb = self.rows.n_rows();
        let rows = FallbackRows {
            weights: &self.weights,
            y,
            g: &self.g,
            h: &self.h,
            kinds: &mut self.kinds,
            barriers: nb,
        };
        fall_back_keeping_barriers(&mut self.qp, rows, &mut self.solution, &mut self.fallback)?;
        Ok(())
    }

    /// The QP of the last [`Self::filter`] call as it was solved: every row `g · ŷ ≤ h` with
    /// what it stands for, whether it was active and, after a relaxation, the bound it was
    /// loosened to; the reference `y` and the answer `ŷ`. Empty before the first call.
    pub fn view(&self) -> QpView {
        let nu = self.last_y.len();
        let nb = self.rows.n_rows();
        let slack = match self.solution.status {
            QpStatus::Solved => None,
            QpStatus::Relaxed { slack } => Some(slack),
        };
        // The solvers hold a loosened row to `g · ŷ ≤ h + s'`, `s' = loosened_slack(s)` (see
        // `qp::dense`).
        let rows = if nu == 0 {
            Vec::new()
        } else {
            self.g
                .chunks_exact(nu)
                .zip(&self.h)
                .enumerate()
                .map(|(i, (g, &h))| {
                    let role = if i < nb {
                        RowRole::Barrier { item: i }
                    } else if i < nb + 2 * nu {
                        let k = i - nb;
                        RowRole::Bound {
                            control: k / 2,
                            upper: k % 2 == 0,
                        }
                    } else {
                        RowRole::Feasibility {
                            index: i - nb - 2 * nu,
                        }
                    };
                    let loosened = match (slack, self.kinds.get(i)) {
                        (Some(s), Some(RowKind::Safety)) => Some(h + crate::qp::loosened_slack(s)),
                        _ => None,
                    };
                    QpRowView {
                        g: g.to_vec(),
                        h,
                        role,
                        active: self.solution.active.get(i).copied().unwrap_or(false),
                        loosened,
                    }
                })
                .collect()
        };
        QpView {
            y: self.last_y.clone(),
            yhat: self.solution.yhat.clone(),
            rows,
            slack,
        }
    }
}

/// What a row of the filter's QP stands for.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "camelCase")]
pub enum RowRole {
    /// The dCBF row of the row source's item `item` (a corner in footprint mode).
    Barrier {
        /// Its index among the items.
        item: usize,
    },
    /// A control-bound row: `ŷ_control ≤ k (u_max − u)` (`upper`) or `−ŷ_control ≤ k (u −
    /// u_min)`.
    Bound {
        /// Which control.
        control: usize,
        /// The upper bound's row.
        upper: bool,
    },
    /// A row of the feasibility layer's certificate (one per minimum found).
    Feasibility {
        /// Its index among the certificate's rows.
        index: usize,
    },
}

/// One row `g · ŷ ≤ h` of a solved QP.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct QpRowView {
    /// `g`, one entry per control.
    pub g: Vec<f64>,
    /// `h`.
    pub h: f64,
    /// What it stands for.
    pub role: RowRole,
    /// Whether it was in the final active set.
    pub active: bool,
    /// After a relaxation, the bound a loosened row was held to (`g · ŷ ≤ loosened`); `None`
    /// for a row kept as posed.
    pub loosened: Option<f64>,
}

/// A filter's QP as solved (see [`DcbfFilter::view`]).
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize)]
pub struct QpView {
    /// The reference `y`.
    pub y: Vec<f64>,
    /// The answer `ŷ = u̇*`.
    pub yhat: Vec<f64>,
    /// The rows in the filter's order: dCBF rows, bound rows (`δ ≤, δ ≥, a ≤, a ≥`), then
    /// the feasibility rows.
    pub rows: Vec<QpRowView>,
    /// The common slack of a relaxed solve (`None`: solved as posed).
    pub slack: Option<f64>,
}

/// The QP of [`fall_back_keeping_barriers`]: its data, with the kinds to rewrite, and how many
/// leading rows are the barriers' (dCBF) rows.
#[derive(Debug)]
pub struct FallbackRows<'a> {
    /// Diagonal of `H`.
    pub weights: &'a [f64],
    /// The reference.
    pub y: &'a [f64],
    /// `G`, row-major.
    pub g: &'a [f64],
    /// `h`.
    pub h: &'a [f64],
    /// The rows' kinds: the barriers' are made hard for the fallback, and made safety rows
    /// again if the fallback is infeasible, so that they always say how `solution` was solved.
    pub kinds: &'a mut [RowKind],
    /// The number of leading dCBF rows.
    pub barriers: usize,
}

/// After a relaxed solve with feasibility rows: the dCBF and bound rows made hard and the
/// certificate's rows alone loosened, by their least common slack, when the dCBF and bound
/// rows are feasible on their own. Outside the certified set (a start the layer could not
/// certify, an obstacle dropped onto the car) the barriers are then kept as long as they can
/// be, while the certificate's rows still pull back toward the set; a common slack would
/// loosen the barriers together with a certificate that no longer holds. The status stays
/// [`QpStatus::Relaxed`], with the slack of the answer given. `spare` is scratch. The filter
/// and the trainer's differentiable op both call this, so that training sees the deployed
/// filter's answer.
pub fn fall_back_keeping_barriers(
    qp: &mut DenseQp,
    rows: FallbackRows<'_>,
    solution: &mut QpSolution,
    spare: &mut QpSolution,
) -> Result<(), QpError> {
    let FallbackRows {
        weights,
        y,
        g,
        h,
        kinds,
        barriers,
    } = rows;
    kinds[..barriers].fill(RowKind::Hard);
    let problem = QpProblem {
        weights,
        y,
        g,
        h,
        kinds,
    };
    match qp.solve(&problem, spare) {
        Ok(()) => {
            std::mem::swap(solution, spare);
            solution.iterations += spare.iterations;
            Ok(())
        }
        // The barriers and the bounds conflict: the common slack's answer stands.
        Err(QpError::HardRowsInfeasible { .. }) => {
            kinds[..barriers].fill(RowKind::Safety);
            Ok(())
        }
        Err(e) => Err(e),
    }
}
