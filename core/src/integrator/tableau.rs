//! Butcher tableaus of explicit Runge–Kutta methods, as data.

/// Error weights `E1 … E7` of DOPRI5 (`dopri5.f`): 5th minus 4th order.
pub(crate) const DOPRI5_E: [f64; 7] = [
    71.0 / 57600.0,
    0.0,
    -71.0 / 16695.0,
    71.0 / 1920.0,
    -17253.0 / 339200.0,
    22.0 / 525.0,
    -1.0 / 40.0,
];

/// Dense-output coefficients `D1 … D7` of DOPRI5 (`dopri5.f`, HNW I, §II.6).
pub(crate) const DOPRI5_D: [f64; 7] = [
    -12715105075.0 / 11282082432.0,
    0.0,
    87487479700.0 / 32700410799.0,
    -10690763975.0 / 1880347072.0,
    701980252875.0 / 199316789632.0,
    -1453857185.0 / 822651844.0,
    69997945.0 / 29380423.0,
];

/// An explicit Runge–Kutta method in Butcher form:
/// `k_i = f(t + c_i h, y + h Σ_{j<i} a_ij k_j)`, `y_new = y + h Σ b_i k_i`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tableau {
    /// Short name of the method.
    pub name: &'static str,
    /// Classical order of the propagated solution `b`.
    pub order: usize,
    /// Nodes `c_i`, one per stage.
    pub c: &'static [f64],
    /// Strictly lower triangular coefficients: row `i` holds `a_i0 … a_i(i−1)`.
    pub a: &'static [&'static [f64]],
    /// Weights `b_i` of the propagated solution.
    pub b: &'static [f64],
    /// Error weights `e_i = b_i − b̂_i` of the embedded solution, so that
    /// `h Σ e_i k_i` is the local error estimate; `None` without embedding.
    pub e: Option<&'static [f64]>,
    /// Coefficients `d_i` of the continuous extension, if any (see
    /// [`Tableau::dopri5`]).
    pub d: Option<&'static [f64]>,
    /// First Same As Last: the last row of `a` equals `b` and the last node
    /// is 1, so the last stage is `f(t + h, y_new)`, the next step's first.
    pub fsal: bool,
}

impl Tableau {
    /// Number of stages.
    pub fn stages(&self) -> usize {
        self.c.len()
    }

    /// The explicit Euler method (order 1): one stage, `b = [1]`.
    /// L. Euler, *Institutiones calculi integralis* (1768); HNW I, §I.7.
    pub fn euler() -> Self {
        Self {
            name: "euler",
            order: 1,
            c: &[0.0],
            a: &[&[]],
            b: &[1.0],
            e: None,
            d: None,
            fsal: false,
        }
    }

    /// Kutta's 3/8 rule, the other 4th-order, 4-stage method of Kutta's paper: what
    /// torchdiffeq's `rk4` runs (`rk4_alt_step_func`), and so what its `fixed_adams` takes for
    /// a step while its history is short (one step per `odeint` call on a period's two ends).
    /// W. Kutta, Z. Math. Phys. 46 (1901) 435–453; HNW I, §II.1, Table 1.2.
    pub fn rk38() -> Self {
        Self {
            name: "rk38",
            order: 4,
            c: &[0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0],
            a: &[&[], &[1.0 / 3.0], &[-1.0 / 3.0, 1.0], &[1.0, -1.0, 1.0]],
            b: &[1.0 / 8.0, 3.0 / 8.0, 3.0 / 8.0, 1.0 / 8.0],
            e: None,
            d: None,
            fsal: false,
        }
    }

    /// The classical 4th-order Runge–Kutta method.
    /// W. Kutta, Z. Math. Phys. 46 (1901) 435–453; HNW I, §II.1.
    pub fn rk4() -> Self {
        Self {
            name: "rk4",
            order: 4,
            c: &[0.0, 0.5, 0.5, 1.0],
            a: &[&[], &[0.5], &[0.0, 0.5], &[0.0, 0.0, 1.0]],
            b: &[1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0],
            e: None,
            d: None,
            fsal: false,
        }
    }

    /// The Dormand–Prince 5(4) pair with 7 stages (FSAL), propagating the
    /// 5th-order solution.
    ///
    /// J. R. Dormand & P. J. Prince, J. Comput. Appl. Math. 6 (1980) 19–26;
    /// coefficients as in HNW I, §II.5, and `dopri5.f`. `e` are
    /// the differences of the 5th- and 4th-order weights (`E1 … E7` of
    /// `dopri5.f`). `d` are the coefficients `D1 … D7` of Hairer's
    /// 4th-order continuous extension (HNW I, §II.6, and `dopri5.f`'s
    /// `CONTD5`): with `θ ∈ [0, 1]`, `Δ = y_new − y`, `r3 = h k_1 − Δ`,
    /// `r4 = Δ − h k_7 − r3`, `r5 = h Σ d_i k_i`,
    /// `y(t + θh) ≈ y + θ(Δ + (1−θ)(r3 + θ(r4 + (1−θ) r5)))`.
    pub fn dopri5() -> Self {
        Self {
            name: "dopri5",
            order: 5,
            c: &[0.0, 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0, 1.0, 1.0],
            a: &[
                &[],
                &[1.0 / 5.0],
                &[3.0 / 40.0, 9.0 / 40.0],
                &[44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0],
                &[
                    19372.0 / 6561.0,
                    -25360.0 / 2187.0,
                    64448.0 / 6561.0,
                    -212.0 / 729.0,
                ],
                &[
                    9017.0 / 3168.0,
                    -355.0 / 33.0,
                    46732.0 / 5247.0,
                    49.0 / 176.0,
                    -5103.0 / 18656.0,
                ],
                &[
                    35.0 / 384.0,
                    0.0,
                    500.0 / 1113.0,
                    125.0 / 192.0,
                    -2187.0 / 6784.0,
                    11.0 / 84.0,
                ],
            ],
            b: &[
                35.0 / 384.0,
                0.0,
                500.0 / 1113.0,
                125.0 / 192.0,
                -2187.0 / 6784.0,
                11.0 / 84.0,
                0.0,
            ],
            e: Some(&DOPRI5_E),
            d: Some(&DOPRI5_D),
            fsal: true,
        }
    }
}
