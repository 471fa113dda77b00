//! Your own system through the whole chain: a planar quadrotor whose controls, its rotor speeds,
//! enter the dynamics through their squares (not affinely), kept above a floor and within a tilt
//! limit while a reference dives it at the floor with full authority.
//!
//! `ControlSystem` (`PlanarQuadrotor`) + `Barrier` (`QuadrotorBarrier`) → relative degree found
//! by `relative_degree` → `GenericHocbf` (the chain by Taylor-mode differentiation) →
//! `DcbfFilter` (BarrierNet's QP over the rotor accelerations `u̇`) → `run_episode` (dopri5,
//! audited at every 0.01 s sample) — and the same loop without the filter, for contrast.
//!
//! **The gains put the start inside the chain's safe set**: every `ψ_i ≥ 0` of every barrier at
//! `t = 0`, checked below with the chain itself and printed. For the floor `b = pz` with the
//! start's `pz = 1.5 m`, `vz = −0.5 m/s`, `v̇z = 0`: `ψ1 = ḃ + p1 b = −0.5 + 1.5 p1` needs
//! `p1 ≥ 1/3`, and `ψ2 = b̈ + (p1 + p2) ḃ + p1 p2 b` with `p1 = 1` needs `p2 ≥ 1/2`; `p = (1, 2)`
//! is inside with room, and `p1 = 1` also keeps the upward acceleration the chain can ask for near
//! the floor (about `p1² b`) well inside what the rotors give at the tilt limit. The example
//! stops if the start is outside, and shows a pair of gains for which it would be.
//!
//! `cargo run --release -p dcbf-core --example planar_quadrotor`

use dcbf_core::barrier::QuadrotorBarrier;
use dcbf_core::closed_loop::{run_episode, EpisodeGrid, EpisodeSummary};
use dcbf_core::filter::{ControlBounds, DcbfFilter};
use dcbf_core::hocbf::{relative_degree, DcbfRow, GenericHocbf, HocbfParams, RowSource};
use dcbf_core::integrator::{Dopri5Options, Integrator, Method};
use dcbf_core::reference::QuadrotorDiveReference;
use dcbf_core::system::PlanarQuadrotor;

/// Tilt limit, rad.
const TILT_MAX: f64 = 0.5;
/// Rotor speed bounds `(w_min, w_max)`, rad/s.
const SPEEDS: [f64; 2] = [200.0, 1000.0];

type Chain = GenericHocbf<PlanarQuadrotor, QuadrotorBarrier>;

/// `ψ0 … ψm` of every barrier of `chain` at `(x, u)`, `t = 0`.
fn chain_values(chain: &Chain, params: &HocbfParams, x: &[f64], u: &[f64]) -> Vec<Vec<f64>> {
    let mut row = DcbfRow::default();
    (0..chain.n_rows())
        .map(|k| {
            chain
                .row(k, params, x, u, 0.0, &mut row)
                .expect("a valid point");
            row.psi.clone()
        })
        .collect()
}

fn main() {
    let quad = PlanarQuadrotor::default();
    let barriers = QuadrotorBarrier::floor_and_tilt(0.0, TILT_MAX);
    let names = ["floor  pz >= 0", "tilt   phi <= 0.5", "tilt   phi >= -0.5"];
    let bounds = ControlBounds {
        lower: vec![SPEEDS[0]; 2],
        upper: vec![SPEEDS[1]; 2],
        gain: 10.0,
        margin: 0.002,
    };

    // The start: 1.5 m above the floor, sinking at 0.5 m/s, rolled 0.1 rad, the rotors at the
    // speed that holds the vertical acceleration at zero for that roll.
    let phi0: f64 = 0.1;
    let x0 = [0.0, 1.5, phi0, 0.0, -0.5, 0.0];
    let u0 = quad
        .rotor_speeds(quad.mass * quad.gravity / phi0.cos(), 0.0)
        .expect("a positive thrust");

    // 1. The relative degree: the first derivative of b along the flow that depends on u.
    let degrees: Vec<usize> = barriers
        .iter()
        .map(|b| {
            relative_degree(&quad, b, &x0, &u0, 0.0, 6)
                .expect("a valid point")
                .expect("u appears within 6 derivatives")
        })
        .collect();
    assert!(degrees.iter().all(|&d| d == 2), "{degrees:?}");
    let m = degrees[0];

    // 2. One class-K gain per ψ1 … ψm, and the start inside the chain's set.
    let params = HocbfParams::new([1.0, 2.0][..m].to_vec(), 2.0);
    let chain = GenericHocbf::new(quad, barriers.clone());
    let psi0 = chain_values(&chain, &params, &x0, &u0);
    assert!(
        psi0.iter().flatten().all(|&p| p >= 0.0),
        "the start is outside the chain's set: {psi0:?}"
    );
    let low = HocbfParams::new(vec![0.3, 2.0], 2.0);
    let psi_low = chain_values(&chain, &low, &x0, &u0);

    // 3. The filter: three dCBF rows and four rotor-bound rows over u̇ = (ẇ1, ẇ2).
    let mut filter = DcbfFilter::new(chain, bounds.clone(), params.clone());

    // 4. The closed loop: 3 s of 0.1 s periods, audited every 0.01 s, with and without the filter.
    let grid = EpisodeGrid {
        t0: 0.0,
        dt: 0.1,
        periods: 30,
        sample_dt: 0.01,
    };
    let z0: Vec<f64> = x0.iter().chain(&u0).copied().collect();
    let run = |filter: Option<&mut DcbfFilter<Chain>>| {
        let mut reference = QuadrotorDiveReference::new(quad, SPEEDS);
        let mut integrator =
            Integrator::new(Method::Dopri5(Dopri5Options::default())).expect("a valid method");
        run_episode(
            &quad,
            filter,
            &mut reference,
            &barriers,
            &bounds,
            &z0,
            grid,
            &mut integrator,
        )
        .expect("the episode runs")
    };
    let filtered = run(Some(&mut filter));
    let unfiltered = run(None);

    println!("planar quadrotor: x = (px, pz, phi, vx, vz, omega), u = rotor speeds (w1, w2)");
    println!(
        "start: pz = {} m, vz = {} m/s, phi = {} rad, omega = {} rad/s, w = ({:.1}, {:.1}) rad/s \
         in [{}, {}]",
        x0[1], x0[4], x0[2], x0[5], u0[0], u0[1], SPEEDS[0], SPEEDS[1]
    );
    println!(
        "relative degree found by relative_degree: {degrees:?} in u (floor, tilt +, tilt -), \
         so {} in u'",
        m + 1
    );
    println!(
        "gains p = {:?}, theta_p = {} (1/s); the chain at the start:",
        params.p, params.theta_p
    );
    for (name, psi) in names.iter().zip(&psi0) {
        println!("  {name:<19} psi0..psi{m} = {}", fmt(psi));
    }
    println!(
        "  (with p = {:?} the start would be outside: floor psi0..psi{m} = {})",
        low.p,
        fmt(&psi_low[0])
    );
    println!(
        "dive reference (cut the thrust, roll toward {} rad), {} periods of {} s, dopri5, \
         audited every {} s:",
        QuadrotorDiveReference::new(quad, SPEEDS).roll,
        grid.periods,
        grid.dt,
        grid.sample_dt
    );
    report("with the dCBF filter", &filtered, true);
    report("without the filter", &unfiltered, false);
    let z = &filtered.final_state;
    println!(
        "filtered, at t = {:.1} s: pz = {:.3} m, vz = {:.3} m/s, phi = {:.3} rad, w = ({:.1}, {:.1}) \
         rad/s",
        grid.t0 + grid.periods as f64 * grid.dt,
        z[1],
        z[4],
        z[2],
        z[6],
        z[7]
    );
    assert!(
        filtered.min_b >= -1e-3,
        "the filtered loop left the safe set"
    );
    assert_eq!(filtered.relaxed_evals, 0, "a QP was relaxed");
    assert!(
        unfiltered.min_b_each[0] < -1e-3,
        "the dive did not reach the floor"
    );
}

fn fmt(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|p| format!("{p:.3}")).collect();
    format!("[{}]", parts.join(", "))
}

fn report(label: &str, e: &EpisodeSummary, filtered: bool) {
    let [floor, up, down] = e.min_b_each[..] else {
        unreachable!("three barriers")
    };
    let qps = if filtered {
        format!("{} relaxed QPs", e.relaxed_evals)
    } else {
        "no QP".to_string()
    };
    println!(
        "  {label:<21} min b: floor {floor:+.4} m, tilt {up:+.4} / {down:+.4} rad; {} samples, \
         {qps}, rotor bound violation {:.1e}",
        e.samples, e.max_bound_violation
    );
    println!("  {:<21} {}", "", e.stats);
}
