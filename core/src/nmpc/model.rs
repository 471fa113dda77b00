//! The prediction model, its exact Jacobians, the safety rows and the cost of the NMPC expert.

use super::config::NmpcWeights;
use crate::barrier::Barrier;
use crate::real::Real;
use crate::system::{Bicycle, ControlSystem};
use num_dual::DualSVec64;

/// State dimension `(px, py, θ, v)`.
pub const NX: usize = 4;
/// Control dimension `(δ, a)`.
pub const NU: usize = 2;

/// One classical fourth-order Runge–Kutta step (Kutta 1901; Hairer, Nørsett & Wanner,
/// *Solving ODEs I*, §II.1) of length `dt` of the bicycle `ẋ = h(x, u)` with `u` held:
/// `F(x, u) = x + dt/6 (k₁ + 2k₂ + 2k₃ + k₄)`.
///
/// Generic over [`Real`], so that dual numbers give the exact Jacobian of the discrete map.
pub fn rk4_step<S: Real>(bicycle: &Bicycle, x: &[S; NX], u: &[S; NU], dt: f64) -> [S; NX] {
    let zero = || std::array::from_fn::<S, NX, _>(|_| S::cst(0.0));
    let stage = |base: &[S; NX], k: &[S; NX], h: f64| -> [S; NX] {
        let y: [S; NX] = std::array::from_fn(|i| base[i].clone() + k[i].clone() * h);
        let mut out = zero();
        bicycle.h(&y, u, &mut out);
        out
    };
    let mut k1 = zero();
    bicycle.h(x, u, &mut k1);
    let k2 = stage(x, &k1, 0.5 * dt);
    let k3 = stage(x, &k2, 0.5 * dt);
    let k4 = stage(x, &k3, dt);
    std::array::from_fn(|i| {
        x[i].clone()
            + (k1[i].clone() + k2[i].clone() * 2.0 + k3[i].clone() * 2.0 + k4[i].clone())
                * (dt / 6.0)
    })
}

/// `F(x, u)` and its exact Jacobians `A = ∂F/∂x`, `B = ∂F/∂u` at one node.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Linearisation {
    /// `F(x, u)`.
    pub f: [f64; NX],
    /// `A[i][j] = ∂Fᵢ/∂xⱼ`.
    pub a: [[f64; NX]; NX],
    /// `B[i][j] = ∂Fᵢ/∂uⱼ`.
    pub b: [[f64; NU]; NX],
}

/// The derivative part `j` of a dual number (0 when it carries none).
fn eps<const D: usize>(d: &DualSVec64<D>, j: usize) -> f64 {
    d.eps.0.as_ref().map_or(0.0, |e| e[j])
}

/// [`rk4_step`] evaluated on `DualSVec64<6>` seeded with the unit directions of `(x, u)`:
/// forward-mode automatic differentiation gives `F` and its Jacobian exactly (to rounding),
/// with no finite differences.
pub fn linearise(bicycle: &Bicycle, x: &[f64; NX], u: &[f64; NU], dt: f64) -> Linearisation {
    type D6 = DualSVec64<6>;
    let xd: [D6; NX] = std::array::from_fn(|i| D6::from_re(x[i]).derivative(i));
    let ud: [D6; NU] = std::array::from_fn(|i| D6::from_re(u[i]).derivative(NX + i));
    let fd = rk4_step(bicycle, &xd, &ud, dt);
    let mut lin = Linearisation::default();
    for i in 0..NX {
        lin.f[i] = fd[i].re;
        for j in 0..NX {
            lin.a[i][j] = eps(&fd[i], j);
        }
        for j in 0..NU {
            lin.b[i][j] = eps(&fd[i], NX + j);
        }
    }
    lin
}

/// A safety function's value and exact state gradient at one node: `b(x, t)` and `∂b/∂x`
/// (forward-mode dual numbers over the four states, so any [`Barrier`] of the state works).
pub fn safety_row<B: Barrier>(barrier: &B, x: &[f64; NX], t: f64) -> (f64, [f64; NX]) {
    type D4 = DualSVec64<NX>;
    let xd: [D4; NX] = std::array::from_fn(|i| D4::from_re(x[i]).derivative(i));
    let b = barrier.b(&xd, &D4::from_re(t));
    (b.re, std::array::from_fn(|j| eps(&b, j)))
}

/// The references of the stage cost: desired speed and lane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CostReference {
    /// `v_des`, m/s.
    pub v_des: f64,
    /// `y_lane`, m.
    pub y_lane: f64,
}

/// The quadratic cost `J` of the expert (see [`NmpcWeights`]) of controls `u[k] = u_k` and
/// states `x[k] = x_{k+1}`, `k = 0..N−1`, with `u_{−1} = u_prev`.
pub fn cost(
    w: &NmpcWeights,
    r: &CostReference,
    u_prev: &[f64; NU],
    u: &[[f64; NU]],
    x: &[[f64; NX]],
) -> f64 {
    let mut j = 0.0;
    let mut last = *u_prev;
    for (uk, xk) in u.iter().zip(x) {
        j += w.q_v * (xk[3] - r.v_des).powi(2)
            + w.q_y * (xk[1] - r.y_lane).powi(2)
            + w.q_theta * xk[2].powi(2)
            + w.r_delta * uk[0].powi(2)
            + w.r_a * uk[1].powi(2)
            + w.s_delta * (uk[0] - last[0]).powi(2)
            + w.s_a * (uk[1] - last[1]).powi(2);
        last = *uk;
    }
    j
}

/// `∇J`: the gradient of [`cost`] with respect to the controls (`gu[k]`) and the states
/// (`gx[k]`, the state `x_{k+1}`).
pub fn cost_gradient(
    w: &NmpcWeights,
    r: &CostReference,
    u_prev: &[f64; NU],
    u: &[[f64; NU]],
    x: &[[f64; NX]],
    gu: &mut [[f64; NU]],
    gx: &mut [[f64; NX]],
) {
    let n = u.len();
    let (r_u, s_u) = ([w.r_delta, w.r_a], [w.s_delta, w.s_a]);
    for k in 0..n {
        let last = if k == 0 { *u_prev } else { u[k - 1] };
        for m in 0..NU {
            let mut g = 2.0 * r_u[m] * u[k][m] + 2.0 * s_u[m] * (u[k][m] - last[m]);
            if k + 1 < n {
                g -= 2.0 * s_u[m] * (u[k + 1][m] - u[k][m]);
            }
            gu[k][m] = g;
        }
        gx[k] = [
            0.0,
            2.0 * w.q_y * (x[k][1] - r.y_lane),
            2.0 * w.q_theta * x[k][2],
            2.0 * w.q_v * (x[k][3] - r.v_des),
        ];
    }
}
