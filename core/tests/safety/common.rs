//! Shared fixtures: seeded random points of the case study.

use dcbf_core::prelude::*;
use dcbf_core::rng::SimRng;

/// A random ego state, control and moving obstacle around the case study's operating region.
pub fn random_point(rng: &mut SimRng) -> ([f64; 4], [f64; 2], Obstacle, f64) {
    let x = [
        rng.uniform(-40.0, 40.0),
        rng.uniform(-3.0, 8.0),
        rng.uniform(-0.6, 0.6),
        rng.uniform(5.0, 25.0),
    ];
    let u = [rng.uniform(-0.45, 0.45), rng.uniform(-3.5, 3.5)];
    let mut obstacle = Obstacle::new(
        rng.uniform(-10.0, 10.0),
        rng.uniform(-1.0, 1.0),
        rng.uniform(8.0, 12.0),
    );
    obstacle.vy = rng.uniform(-0.5, 0.5);
    let t = rng.uniform(0.0, 3.0);
    (x, u, obstacle, t)
}

/// Random positive gains `(p1, p2, ϑp)`.
pub fn random_params(rng: &mut SimRng) -> HocbfParams {
    HocbfParams::new(
        vec![rng.uniform(0.5, 4.0), rng.uniform(0.5, 4.0)],
        rng.uniform(0.5, 4.0),
    )
}

/// `|a − b| ≤ tol · max(1, |a|, |b|)`.
pub fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * 1f64.max(a.abs()).max(b.abs())
}
