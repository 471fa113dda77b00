use super::ControlSystem;
use crate::real::Real;

/// A planar quadrotor (two rotors in the vertical `x`–`z` plane) whose controls are its rotor
/// speeds: state `x = (px, pz, φ, vx, vz, ω)` (m, m, rad, m/s, m/s, rad/s), control
/// `u = (w1, w2)` (rad/s), with the rotor thrusts `T_i = k w_i²`:
///
/// `ṗx = vx`, `ṗz = vz`, `φ̇ = ω`,
/// `v̇x = −(k/m)(w1² + w2²) sin φ`, `v̇z = (k/m)(w1² + w2²) cos φ − g`,
/// `ω̇ = (l k / I)(w1² − w2²)`.
///
/// `φ` is the roll angle, positive counter-clockwise (from `+x` toward `+z`): rotor 1 sits at
/// `+l` along the body's `x` axis, rotor 2 at `−l`, so more thrust on rotor 1 rolls the vehicle
/// positive, and the thrust axis `(−sin φ, cos φ)` then leans toward `−x`.
///
/// The control enters **non-affinely**, through the squares `w_i²` (the propellers' thrust
/// law), so the classic CBF-QP over `u` would not be a QP. As for the bicycle, the filter acts on
/// `u̇ = (ẇ1, ẇ2)` instead: the rotor speeds become states of the synthesized model `z = (x, u)`
/// and `ψ(m+1)` is linear in `u̇`. A position or attitude barrier has relative degree 2 in `u`
/// (`u` first appears in `b̈`, through `v̇` or `ω̇`), hence 3 in `u̇`; its `∂b̈/∂u` is
/// proportional to the rotor speeds, so it vanishes only if a rotor stops, which the control
/// bounds `w_i ≥ w_min > 0` rule out.
///
/// ```
/// use dcbf_core::system::{ControlSystem, PlanarQuadrotor};
///
/// let quad = PlanarQuadrotor::default();
/// let w = quad.hover_speed();
/// let mut xdot = [0.0; 6];
/// quad.h(&[0.0, 1.0, 0.0, 0.0, 0.0, 0.0], &[w, w], &mut xdot);
/// assert!(xdot.iter().all(|v| v.abs() < 1e-12)); // hovering: nothing moves
/// ```
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlanarQuadrotor {
    /// Mass `m`, kg (1).
    pub mass: f64,
    /// Moment of inertia `I` about the roll axis, kg m² (0.01).
    pub inertia: f64,
    /// Arm `l`, the distance of each rotor from the centre, m (0.2).
    pub arm: f64,
    /// Thrust coefficient `k` of `T = k w²`, N s²/rad² (1e-5).
    pub thrust_coefficient: f64,
    /// Gravity `g`, m/s² (9.81).
    pub gravity: f64,
}

impl Default for PlanarQuadrotor {
    /// A 1 kg vehicle with 0.2 m arms, `I = 0.01 kg m²` and `k = 1e-5 N s²`: it hovers at
    /// `w ≈ 700 rad/s` per rotor.
    fn default() -> Self {
        Self {
            mass: 1.0,
            inertia: 0.01,
            arm: 0.2,
            thrust_coefficient: 1e-5,
            gravity: 9.81,
        }
    }
}

impl PlanarQuadrotor {
    /// Index of `px` in the state.
    pub const PX: usize = 0;
    /// Index of `pz` (height) in the state.
    pub const PZ: usize = 1;
    /// Index of the roll angle `φ` in the state.
    pub const PHI: usize = 2;
    /// Index of `vx` in the state.
    pub const VX: usize = 3;
    /// Index of `vz` in the state.
    pub const VZ: usize = 4;
    /// Index of the roll rate `ω` in the state.
    pub const OMEGA: usize = 5;

    /// The rotor speed at which both rotors together hold the level vehicle still,
    /// `√(m g / 2k)`, rad/s.
    pub fn hover_speed(&self) -> f64 {
        (self.mass * self.gravity / (2.0 * self.thrust_coefficient)).sqrt()
    }

    /// The collective thrust `T = k (w1² + w2²)`, N, and the roll torque
    /// `τ = l k (w1² − w2²)`, N m, of the rotor speeds `u`.
    pub fn thrust_and_torque(&self, u: &[f64]) -> (f64, f64) {
        let (s1, s2) = (u[0] * u[0], u[1] * u[1]);
        let k = self.thrust_coefficient;
        (k * (s1 + s2), self.arm * k * (s1 - s2))
    }

    /// The rotor speeds `(w1, w2)` that give the collective thrust `thrust` (N) and the roll
    /// torque `torque` (N m), the inverse of [`Self::thrust_and_torque`]; `None` if a rotor would
    /// have to push down (`w_i²` < 0) or an input is not finite.
    pub fn rotor_speeds(&self, thrust: f64, torque: f64) -> Option<[f64; 2]> {
        let k = self.thrust_coefficient;
        let s1 = (thrust + torque / self.arm) / (2.0 * k);
        let s2 = (thrust - torque / self.arm) / (2.0 * k);
        (s1.is_finite() && s2.is_finite() && s1 >= 0.0 && s2 >= 0.0).then(|| [s1.sqrt(), s2.sqrt()])
    }
}

impl ControlSystem for PlanarQuadrotor {
    fn nx(&self) -> usize {
        6
    }

    fn nu(&self) -> usize {
        2
    }

    #[inline]
    fn h<S: Real>(&self, x: &[S], u: &[S], xdot: &mut [S]) {
        let (s1, s2) = (u[0].square(), u[1].square());
        let (sin, cos) = x[Self::PHI].sin_cos();
        // Collective thrust per unit mass, (k/m)(w1² + w2²), and roll acceleration.
        let thrust = (s1.clone() + s2.clone()) * (self.thrust_coefficient / self.mass);
        let roll = (s1 - s2) * (self.arm * self.thrust_coefficient / self.inertia);
        xdot[Self::PX] = x[Self::VX].clone();
        xdot[Self::PZ] = x[Self::VZ].clone();
        xdot[Self::PHI] = x[Self::OMEGA].clone();
        xdot[Self::VX] = -(thrust.clone() * sin);
        xdot[Self::VZ] = thrust * cos - self.gravity;
        xdot[Self::OMEGA] = roll;
    }
}
