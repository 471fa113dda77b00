//! A second non-affine system through the whole chain: the planar quadrotor (rotor speeds enter
//! through their squares) with a floor and two tilt limits, `relative_degree` → `GenericHocbf` →
//! `DcbfFilter` → `run_episode`, under a reference that dives it at the floor with full authority.
//! From interior starts and starts on the boundary of the chain's set (`ψ_i = 0`), the filter
//! keeps every barrier `≥ −1e-3` at every 0.01 s sample with no relaxed QP; the same loop without
//! the filter goes through the floor. The same set-up as `core/examples/planar_quadrotor.rs`.

use dcbf_core::barrier::QuadrotorBarrier;
use dcbf_core::closed_loop::{run_episode, EpisodeGrid, EpisodeSummary};
use dcbf_core::filter::{ControlBounds, DcbfFilter};
use dcbf_core::hocbf::{relative_degree, DcbfRow, GenericHocbf, HocbfParams, RowSource};
use dcbf_core::integrator::{Dopri5Options, Integrator, Method};
use dcbf_core::reference::QuadrotorDiveReference;
use dcbf_core::rng::SimRng;
use dcbf_core::system::PlanarQuadrotor;
use wasm_bindgen_test::wasm_bindgen_test;

const TOLERANCE: f64 = -1e-3;
const TILT_MAX: f64 = 0.5;
const SPEEDS: [f64; 2] = [200.0, 1000.0];
/// The class-K gains `p1, p2` and `ϑp`, 1/s.
const P: [f64; 2] = [1.0, 2.0];
const THETA_P: f64 = 2.0;

type Chain = GenericHocbf<PlanarQuadrotor, QuadrotorBarrier>;

fn barriers() -> Vec<QuadrotorBarrier> {
    QuadrotorBarrier::floor_and_tilt(0.0, TILT_MAX)
}

fn bounds() -> ControlBounds {
    ControlBounds {
        lower: vec![SPEEDS[0]; 2],
        upper: vec![SPEEDS[1]; 2],
        gain: 10.0,
        margin: 0.002,
    }
}

/// A start `(x, u)` at height `pz`, vertical speed `vz`, roll `phi` and roll rate `omega`, its
/// rotors set for the vertical acceleration `az` (m/s²) and the roll acceleration `alpha`
/// (rad/s²).
fn start(pz: f64, vz: f64, phi: f64, omega: f64, az: f64, alpha: f64) -> ([f64; 6], [f64; 2]) {
    let q = PlanarQuadrotor::default();
    let thrust = q.mass * (az + q.gravity) / phi.cos();
    let u = q
        .rotor_speeds(thrust, q.inertia * alpha)
        .expect("positive rotor thrusts");
    ([0.0, pz, phi, 0.0, vz, omega], u)
}

/// Named starts: interior ones and ones on the boundary of the chain's set (some `ψ_i = 0`).
/// With `p = (1, 2)`: floor `ψ1 = vz + pz`, `ψ2 = az + 3 vz + 2 pz`; tilt (`+`) `ψ1 = −ω +
/// (0.5 − φ)`, `ψ2 = −α − 3ω + 2 (0.5 − φ)`.
fn starts() -> Vec<(&'static str, [f64; 6], [f64; 2])> {
    let named = |name, (x, u)| (name, x, u);
    vec![
        named("interior", start(1.5, -0.5, 0.1, 0.0, 0.0, 0.0)),
        named(
            "on the floor, hovering",
            start(0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        ),
        // ψ1 = ψ2 = 0 for the floor: falling as fast as the chain allows.
        named("falling at the limit", start(1.0, -1.0, 0.0, 0.0, 1.0, 0.0)),
        // The same from 3 m, rolled 0.2 rad: the chain asks for the most thrust.
        named("high and fast", start(3.0, -3.0, 0.2, 0.0, 3.0, 0.0)),
        // ψ0 = ψ1 = ψ2 = 0 for the tilt limit φ ≤ 0.5.
        named(
            "at the tilt limit",
            start(1.0, 0.0, TILT_MAX, 0.0, 0.0, 0.0),
        ),
        // ψ1 = ψ2 = 0 for the tilt limit: rolling toward it as fast as the chain allows.
        named("rolling at the limit", start(1.0, 0.0, 0.3, 0.2, 0.0, -0.2)),
    ]
}

/// `count` seeded starts inside the chain's set, their rotor speeds inside the enforced bounds:
/// heights up to 4 m, sinking at up to 4 m/s, any roll within the limits, rolling at up to
/// 1 rad/s, accelerating up to 5 m/s² down or 6 m/s² up and 3 rad/s² in roll.
fn sampled_starts(count: usize, seed: u64) -> Vec<([f64; 6], [f64; 2])> {
    let mut rng = SimRng::new(seed);
    let chain = GenericHocbf::new(PlanarQuadrotor::default(), barriers());
    let (params, bounds) = (params(2), bounds());
    let mut out = Vec::new();
    let mut draws = 0;
    while out.len() < count {
        draws += 1;
        assert!(
            draws < 100 * count,
            "the start family is mostly outside the set"
        );
        let (x, u) = start(
            rng.uniform(0.0, 4.0),
            rng.uniform(-4.0, 2.0),
            rng.uniform(-TILT_MAX, TILT_MAX),
            rng.uniform(-1.0, 1.0),
            rng.uniform(-5.0, 6.0),
            rng.uniform(-3.0, 3.0),
        );
        let inside_bounds = u.iter().enumerate().all(|(i, &w)| {
            let (lo, hi) = bounds.enforced(i);
            (lo..=hi).contains(&w)
        });
        let psi = psi(&chain, &params, &x, &u);
        if inside_bounds && psi.iter().flatten().all(|&v| v >= 0.0) {
            out.push((x, u));
        }
    }
    eprintln!("{count} starts inside the set from {draws} draws");
    out
}

fn params(m: usize) -> HocbfParams {
    HocbfParams::new(P[..m].to_vec(), THETA_P)
}

/// The chain's values `ψ0 … ψm` of every barrier at the start.
fn psi(chain: &Chain, params: &HocbfParams, x: &[f64], u: &[f64]) -> Vec<Vec<f64>> {
    let mut row = DcbfRow::default();
    (0..chain.n_rows())
        .map(|k| {
            chain.row(k, params, x, u, 0.0, &mut row).unwrap();
            row.psi.clone()
        })
        .collect()
}

fn episode(x: &[f64; 6], u: &[f64; 2], roll: f64, filtered: bool) -> EpisodeSummary {
    episode_with(barriers(), x, u, roll, filtered)
}

/// The episode with the filter (if `filtered`) over `barriers`, each audited.
fn episode_with(
    barriers: Vec<QuadrotorBarrier>,
    x: &[f64; 6],
    u: &[f64; 2],
    roll: f64,
    filtered: bool,
) -> EpisodeSummary {
    let quad = PlanarQuadrotor::default();
    // The chain's order from the start, as a user would find it.
    let m = relative_degree(&quad, &barriers[0], x, u, 0.0, 6).unwrap();
    assert_eq!(m, Some(2));
    let mut filter = DcbfFilter::new(
        GenericHocbf::new(quad, barriers.clone()),
        bounds(),
        params(m.unwrap()),
    );
    let mut reference = QuadrotorDiveReference::new(quad, SPEEDS);
    reference.roll = roll;
    let z0: Vec<f64> = x.iter().chain(u).copied().collect();
    let grid = EpisodeGrid {
        t0: 0.0,
        dt: 0.1,
        periods: 30,
        sample_dt: 0.01,
    };
    let mut integrator = Integrator::new(Method::Dopri5(Dopri5Options::default())).unwrap();
    let e = run_episode(
        &quad,
        filtered.then_some(&mut filter),
        &mut reference,
        &barriers,
        &bounds(),
        &z0,
        grid,
        &mut integrator,
    )
    .unwrap();
    assert_eq!(e.samples, 301);
    e
}

#[wasm_bindgen_test(unsupported = test)]
fn quadrotor_relative_degree_is_two_in_the_rotor_speeds() {
    let quad = PlanarQuadrotor::default();
    for (name, x, u) in starts() {
        for b in barriers() {
            let found = relative_degree(&quad, &b, &x, &u, 0.0, 6).unwrap();
            assert_eq!(found, Some(2), "{name}, {b:?}");
        }
    }
    // A chain built for too high a degree is refused, naming where u appeared; too low a degree
    // is not an error but a row that cannot act (u does not reach ψ1: a = 0).
    let (_, x, u) = &starts()[0];
    let chain = GenericHocbf::new(quad, barriers());
    let mut row = DcbfRow::default();
    chain.row(0, &params(1), x, u, 0.0, &mut row).unwrap();
    assert_eq!(row.a, [0.0, 0.0]);
    chain.row(0, &params(2), x, u, 0.0, &mut row).unwrap();
    assert!(row.a.iter().all(|&a| a > 0.0), "{row:?}");
    let three = HocbfParams::new(vec![1.0, 2.0, 3.0], THETA_P);
    let err = chain.row(0, &three, x, u, 0.0, &mut row).unwrap_err();
    assert_eq!(
        err,
        dcbf_core::hocbf::HocbfError::RelativeDegree { given: 3, found: 2 }
    );
}

#[wasm_bindgen_test(unsupported = test)]
fn quadrotor_starts_are_in_the_chain_set_some_on_its_boundary() {
    let chain = GenericHocbf::new(PlanarQuadrotor::default(), barriers());
    let params = params(2);
    let mut on_boundary = 0;
    for (name, x, u) in starts() {
        let psi = psi(&chain, &params, &x, &u);
        for (k, p) in psi.iter().enumerate() {
            assert!(p.iter().all(|&v| v >= -1e-9), "{name}, barrier {k}: {p:?}");
        }
        let zero = psi.iter().flatten().any(|v| v.abs() <= 1e-9);
        on_boundary += usize::from(zero);
        if name != "interior" {
            assert!(zero, "{name} was meant to be on the boundary: {psi:?}");
        }
    }
    assert_eq!(on_boundary, starts().len() - 1);
}

#[wasm_bindgen_test(unsupported = test)]
fn quadrotor_filter_keeps_floor_and_tilt_under_a_dive() {
    for (name, x, u) in starts() {
        // Rolling either way, so that both tilt limits are pushed.
        for roll in [1.2, -1.2] {
            let e = episode(&x, &u, roll, true);
            let each: Vec<String> = e.min_b_each.iter().map(|b| format!("{b:.3e}")).collect();
            eprintln!(
                "{name}, roll {roll:+}: min b (floor, tilt +, tilt -) = {}, relaxed = {}",
                each.join(", "),
                e.relaxed_evals
            );
            assert!(
                e.min_b >= TOLERANCE,
                "{name}, roll {roll}: min b = {} at t = {} ({:?})",
                e.min_b,
                e.min_b_time,
                e.min_b_each
            );
            assert_eq!(e.relaxed_evals, 0, "{name}, roll {roll}");
            assert!(e.max_bound_violation <= 1e-9, "{name}, roll {roll}");
        }
    }
}

/// Seeded starts anywhere in the family's part of the set (2,000 of them, both rolls, gave
/// 0 relaxed QPs and `min b = 2.9e-4`; 20 here keep the test fast).
#[wasm_bindgen_test(unsupported = test)]
fn quadrotor_filter_keeps_sampled_starts_safe() {
    let mut worst = f64::INFINITY;
    for (i, (x, u)) in sampled_starts(20, 5).iter().enumerate() {
        for roll in [1.2, -1.2] {
            let e = episode(x, u, roll, true);
            assert!(
                e.min_b >= TOLERANCE,
                "start {i} {x:?} {u:?}, roll {roll}: {:?}",
                e.min_b_each
            );
            assert_eq!(e.relaxed_evals, 0, "start {i} {x:?} {u:?}, roll {roll}");
            assert!(e.max_bound_violation <= 1e-9, "start {i}, roll {roll}");
            worst = worst.min(e.min_b);
        }
    }
    eprintln!("20 sampled starts, both rolls: min b = {worst:.3e}, 0 relaxed QPs");
}

#[wasm_bindgen_test(unsupported = test)]
fn quadrotor_without_the_filter_goes_through_the_floor() {
    for (name, x, u) in starts() {
        let e = episode(&x, &u, 1.2, false);
        assert!(
            e.min_b_each[0] < -1.0,
            "{name}: floor min b = {}",
            e.min_b_each[0]
        );
        // and past the tilt limit
        assert!(e.min_b_each[1] < -0.5, "{name}: {:?}", e.min_b_each);
    }
}

/// Why the tilt limits are there: with the floor's row alone, the dive rolls the vehicle over,
/// the thrust loses its vertical authority and the QP has to be relaxed; the vehicle tumbles
/// through the floor.
#[wasm_bindgen_test(unsupported = test)]
fn quadrotor_floor_alone_is_not_enough() {
    let (_, x, u) = &starts()[0];
    let floor = vec![QuadrotorBarrier::Floor { z_min: 0.0 }];
    let e = episode_with(floor, x, u, 1.2, true);
    eprintln!(
        "floor only: min b = {:.3e}, {} relaxed evaluations, largest slack {:.3e}",
        e.min_b, e.relaxed_evals, e.max_slack
    );
    assert!(e.relaxed_evals > 0);
    assert!(e.min_b < -1.0, "min b = {}", e.min_b);
}
