//! A 2-D LiDAR simulator for the highway scene: rays cast from the ego vehicle's centre against
//! oriented rectangles (the other vehicles), with the paper's uniform range-reduction noise.
//!
//! # Conventions
//!
//! * **Ray angles.** A LiDAR with `rays = n` casts ray `k` (`k = 0..n`) at the angle
//!   `2πk/n` *relative to the ego heading*, counter-clockwise, so ray 0 points straight ahead,
//!   ray `n/4` to the left (+90°), ray `n/2` straight back and ray `3n/4` to the right (−90°).
//!   From the pose `[px, py, θ]` ray `k` starts at `(px, py)` and points at the absolute angle
//!   `θ + 2πk/n`.
//! * **Distances.** Each ray reports the distance `t ≥ 0` to the first point of the closed
//!   rectangles it touches, or `range` when it touches nothing within `range` (a touch at
//!   exactly `range` also reports `range`). An origin inside or on the boundary of a rectangle
//!   gives 0 for every ray.
//! * **Grazing.** Rectangles are closed sets: a ray that grazes a corner or runs exactly along
//!   an edge hits, at the first boundary point it touches. The test is done in the rectangle's
//!   frame by the slab method; a ray whose direction component along an axis is exactly 0 is
//!   inside that slab for all `t` when `|offset| ≤ half-extent` and never otherwise, so no
//!   division by zero (and no NaN) occurs.
//! * **Overflow.** Inputs only have to be finite; a rectangle whose offset from the ego
//!   overflows `f64` (coordinates near `±f64::MAX`) is treated as not hit.
//! * **Noise** (`noise = q`): each ray's distance is reduced by an independent draw
//!   `U_k = rng.uniform(0, q·range)` and clamped at 0, `d_k ← max(0, d_k − U_k)`; one draw per
//!   ray in ray order, also for rays that missed, so one noisy scan always consumes exactly
//!   `rays` draws (none when `q = 0`).

use crate::rng::SimRng;
use std::f64::consts::TAU;

/// The largest accepted ray count (so that a huge `rays` is a typed error, not an allocation
/// failure).
pub const MAX_RAYS: usize = 1 << 20;

/// LiDAR configuration. The default is the design's sensor: 100 rays evenly over 360°, range
/// 30 m, no noise.
#[derive(Clone, Debug, PartialEq)]
pub struct LidarConfig {
    /// Number of rays, evenly spaced over 360° (`1..=MAX_RAYS`; default 100).
    pub rays: usize,
    /// Maximum range in metres, finite and > 0 (default 30).
    pub range: f64,
    /// Noise level `q` in `[0, 1]`: each distance is reduced by a uniform draw in
    /// `[0, q·range)` and clamped at 0. `0` is a clean sensor, `0.4` the paper's 40 %.
    pub noise: f64,
}

impl Default for LidarConfig {
    fn default() -> Self {
        Self {
            rays: 100,
            range: 30.0,
            noise: 0.0,
        }
    }
}

impl LidarConfig {
    /// Checks `rays` in `1..=MAX_RAYS`, `range` finite and > 0, `noise` finite and in `[0, 1]`.
    pub fn validate(&self) -> Result<(), LidarError> {
        if self.rays == 0 || self.rays > MAX_RAYS {
            return Err(LidarError::InvalidRays {
                value: self.rays,
                max: MAX_RAYS,
            });
        }
        if !self.range.is_finite() || self.range <= 0.0 {
            return Err(LidarError::InvalidConfig {
                field: "range",
                value: self.range,
                reason: "must be finite and > 0",
            });
        }
        if !self.noise.is_finite() || !(0.0..=1.0).contains(&self.noise) {
            return Err(LidarError::InvalidConfig {
                field: "noise",
                value: self.noise,
                reason: "must be finite and in [0, 1]",
            });
        }
        Ok(())
    }
}

/// What was wrong with a LiDAR configuration or a scan's input.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum LidarError {
    /// `rays` is 0 or above [`MAX_RAYS`].
    #[error("LiDAR config field `rays` = {value}: must be in 1..={max}")]
    InvalidRays {
        /// The rejected ray count.
        value: usize,
        /// The largest accepted ray count.
        max: usize,
    },
    /// A floating-point configuration field (`range` or `noise`) is out of its domain.
    #[error("LiDAR config field `{field}` = {value}: {reason}")]
    InvalidConfig {
        /// The field's name.
        field: &'static str,
        /// The rejected value.
        value: f64,
        /// Why it was rejected.
        reason: &'static str,
    },
    /// A pose component (`px`, `py` or `theta`) is not finite.
    #[error("LiDAR pose component `{field}` = {value}: must be finite")]
    InvalidPose {
        /// `"px"`, `"py"` or `"theta"`.
        field: &'static str,
        /// The rejected value.
        value: f64,
    },
    /// A rectangle field is not finite, or its length or width is not > 0.
    #[error("rectangle {index} field `{field}` = {value}: {reason}")]
    InvalidRect {
        /// Index of the rectangle in the slice passed to the scan.
        index: usize,
        /// `"cx"`, `"cy"`, `"heading"`, `"length"` or `"width"`.
        field: &'static str,
        /// The rejected value.
        value: f64,
        /// Why it was rejected.
        reason: &'static str,
    },
    /// The output buffer's length is not the number of rays.
    #[error("LiDAR output buffer has length {found}, expected {expected} (one per ray)")]
    OutputLength {
        /// The configured number of rays.
        expected: usize,
        /// The buffer's length.
        found: usize,
    },
}

pub use crate::geometry::Rect;

impl Rect {
    fn validate(&self, index: usize) -> Result<(), LidarError> {
        let fields = [
            ("cx", self.cx),
            ("cy", self.cy),
            ("heading", self.heading),
            ("length", self.length),
            ("width", self.width),
        ];
        for (field, value) in fields {
            if !value.is_finite() {
                return Err(LidarError::InvalidRect {
                    index,
                    field,
                    value,
                    reason: "must be finite",
                });
            }
        }
        for (field, value) in [("length", self.length), ("width", self.width)] {
            if value <= 0.0 {
                return Err(LidarError::InvalidRect {
                    index,
                    field,
                    value,
                    reason: "must be > 0",
                });
            }
        }
        Ok(())
    }
}

/// A LiDAR: its configuration and the unit directions `(cos, sin)` of its ray angles
/// `2πk/rays` relative to the ego heading.
#[derive(Clone, Debug, PartialEq)]
pub struct Lidar {
    config: LidarConfig,
    dirs: Vec<(f64, f64)>,
}

impl Lidar {
    /// A LiDAR for a validated `config`.
    pub fn new(config: LidarConfig) -> Result<Self, LidarError> {
        config.validate()?;
        let n = config.rays as f64;
        let dirs = (0..config.rays)
            .map(|k| {
                let (s, c) = sin_cos(TAU * k as f64 / n);
                (c, s)
            })
            .collect();
        Ok(Self { config, dirs })
    }

    /// The configuration.
    pub fn config(&self) -> &LidarConfig {
        &self.config
    }

    /// Casts every ray from the pose `[px, py, θ]` against `rects` and writes the distances
    /// into `out` (see the module docs for the conventions): ray `k` points at the absolute
    /// angle `θ + 2πk/rays`, its distance is the first touch of any (closed) rectangle or
    /// `range` when there is none within range, and 0 when the origin is inside or on a
    /// rectangle. `out.len()` must equal `rays`. The input is checked before anything is
    /// written; no allocation.
    pub fn scan(&self, pose: [f64; 3], rects: &[Rect], out: &mut [f64]) -> Result<(), LidarError> {
        for (field, value) in [("px", pose[0]), ("py", pose[1]), ("theta", pose[2])] {
            if !value.is_finite() {
                return Err(LidarError::InvalidPose { field, value });
            }
        }
        for (index, rect) in rects.iter().enumerate() {
            rect.validate(index)?;
        }
        if out.len() != self.config.rays {
            return Err(LidarError::OutputLength {
                expected: self.config.rays,
                found: out.len(),
            });
        }

        out.fill(self.config.range);
        let [px, py, theta] = pose;
        for rect in rects {
            // The ray origin in the rectangle's frame.
            let (sh, ch) = sin_cos(rect.heading);
            let (dx, dy) = (px - rect.cx, py - rect.cy);
            let (ox, oy) = (dx * ch + dy * sh, -dx * sh + dy * ch);
            if !(ox.is_finite() && oy.is_finite()) {
                // The offset overflowed f64 (coordinates near ±f64::MAX): treated as a miss
                // rather than letting ∞·0 = NaN into the slab test.
                continue;
            }
            let (a, b) = (0.5 * rect.length, 0.5 * rect.width);
            // Ray directions in the rectangle's frame: the relative directions rotated by θ − h.
            let (sr, cr) = sin_cos(theta - rect.heading);
            for (d, &(c, s)) in out.iter_mut().zip(&self.dirs) {
                let (ux, uy) = (c * cr - s * sr, c * sr + s * cr);
                if let Some(t) = ray_box_entry(ox, oy, ux, uy, a, b) {
                    if t < *d {
                        *d = t;
                    }
                }
            }
        }
        Ok(())
    }

    /// [`scan`](Self::scan), then the noise model `d_k ← max(0, d_k − U_k)` with
    /// `U_k = rng.uniform(0, noise·range)`, one draw per ray in ray order `k = 0..rays`, drawn
    /// also for rays that missed: a scan always consumes exactly `rays` draws, whatever the
    /// scene. With `noise == 0` no draw is consumed and the result is `scan`'s. On an input
    /// error nothing is drawn.
    pub fn scan_noisy(
        &self,
        pose: [f64; 3],
        rects: &[Rect],
        rng: &mut SimRng,
        out: &mut [f64],
    ) -> Result<(), LidarError> {
        self.scan(pose, rects, out)?;
        add_noise(out, self.config.noise, self.config.range, rng);
        Ok(())
    }

    /// The world point where ray `k` ends at `distance`: `(px, py) + distance · (cos, sin)(θ +
    /// 2πk/rays)`, for drawing the rays. `k` is taken modulo `rays` (the ray angle is
    /// periodic in `k`). Non-finite input gives non-finite output.
    pub fn endpoint(&self, pose: [f64; 3], k: usize, distance: f64) -> (f64, f64) {
        let [px, py, theta] = pose;
        let (c, s) = self.dirs[k % self.dirs.len()];
        let (st, ct) = sin_cos(theta);
        (
            px + distance * (c * ct - s * st),
            py + distance * (c * st + s * ct),
        )
    }
}

/// The smallest `t ≥ 0` with `(ox, oy) + t·(ux, uy)` in the closed box `|x| ≤ a, |y| ≤ b`, or
/// `None` when the ray never touches it. An origin in the box gives `Some(0.0)` for every
/// direction: each slab then contains `t = 0` (or, when parallel, all `t`), so `lo` stays `+0`.
#[inline]
fn ray_box_entry(ox: f64, oy: f64, ux: f64, uy: f64, a: f64, b: f64) -> Option<f64> {
    let (mut lo, mut hi) = (0.0, f64::INFINITY);
    if clip_slab(ox, ux, a, &mut lo, &mut hi) && clip_slab(oy, uy, b, &mut lo, &mut hi) {
        Some(lo)
    } else {
        None
    }
}

/// Intersects `[lo, hi]` with the `t` where `|o + t·u| ≤ half`; false when the result is empty.
/// Divides (rather than multiplying by `1/u`) so that a subnormal `u` cannot make `0·∞ = NaN`;
/// `u == 0` (also `-0`) is the parallel case.
#[inline]
fn clip_slab(o: f64, u: f64, half: f64, lo: &mut f64, hi: &mut f64) -> bool {
    if u == 0.0 {
        return o.abs() <= half;
    }
    let (t0, t1) = ((-half - o) / u, (half - o) / u);
    let (near, far) = if t0 <= t1 { (t0, t1) } else { (t1, t0) };
    if near > *lo {
        *lo = near;
    }
    if far < *hi {
        *hi = far;
    }
    *lo <= *hi
}

/// `(sin x, cos x)` from `libm`, so that scans are bit-identical natively and in wasm.
#[inline]
fn sin_cos(x: f64) -> (f64, f64) {
    libm::sincos(x)
}

/// The noise model of [`Lidar::scan_noisy`] applied to an existing scan: `d_k ← max(0, d_k −
/// U_k)` with `U_k = rng.uniform(0, noise·range)`, one draw per ray in order; with `noise == 0`
/// nothing is drawn. (The trainer's augmentation of noise-free expert scans.)
pub fn add_noise(distances: &mut [f64], noise: f64, range: f64, rng: &mut SimRng) {
    if noise > 0.0 {
        let max_reduction = noise * range;
        for d in distances.iter_mut() {
            let reduced = *d - rng.uniform(0.0, max_reduction);
            *d = if reduced > 0.0 { reduced } else { 0.0 };
        }
    }
}
