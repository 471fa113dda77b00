//! The case study's numbers (`docs/guarantee.md`, section 1), in one place.

use crate::barrier::DiskBarrier;
use crate::closed_loop::EpisodeGrid;
use crate::filter::ControlBounds;
use crate::hocbf::HocbfParams;
use crate::obstacle::Obstacle;
use crate::system::Bicycle;
use thiserror::Error;

/// A configuration value out of range.
#[derive(Debug, Error, Clone, PartialEq)]
#[error("configuration: {field} = {value} ({reason})")]
pub struct ConfigError {
    /// The field's name.
    pub field: &'static str,
    /// The value given.
    pub value: f64,
    /// What it must satisfy.
    pub reason: &'static str,
}

/// The highway overtaking case study. Every number has its unit and typical range.
#[derive(Clone, Debug, PartialEq)]
pub struct CaseStudy {
    /// Ego wheelbase `l`, m (2.5).
    pub wheelbase: f64,
    /// Ego's length, m (5; for the collision check of the true rectangles).
    pub ego_length: f64,
    /// Ego's width, m (2).
    pub ego_width: f64,
    /// Preceding vehicle's length, m (5).
    pub obstacle_length: f64,
    /// Preceding vehicle's width, m (2).
    pub obstacle_width: f64,
    /// Preceding vehicle's default speed `v0`, m/s (10).
    pub obstacle_speed: f64,
    /// Disk radius `r`, m (15.5).
    pub radius: f64,
    /// Offset `y_off` of the disk's centre below the obstacle, m (12).
    pub y_offset: f64,
    /// Class-K gains `p1, p2`, 1/s (2, 2).
    pub p: [f64; 2],
    /// dCBF gain `ϑp`, 1/s (2; trainable).
    pub theta_p: f64,
    /// Steering bound `|δ| ≤ delta_max`, rad (0.5).
    pub delta_max: f64,
    /// Acceleration bound `|a| ≤ accel_max`, m/s² (4).
    pub accel_max: f64,
    /// Gain `k` of the control-bound CBFs `±u̇ + k(…) ≥ 0`, 1/s (1).
    pub bound_gain: f64,
    /// Tightening of the control-bound CBFs, a fraction of each bound's half-width (0.002: the
    /// rows keep `|δ| ≤ 0.499`, `|a| ≤ 3.992`, so that integration error stays inside the true
    /// bounds; see [`ControlBounds`]).
    pub bound_margin: f64,
    /// Desired ego speed, m/s (20).
    pub v_des: f64,
    /// Sampling period `Δt`, s (0.1).
    pub dt: f64,
    /// Periods per episode (100).
    pub periods: usize,
    /// Spacing of the audited trajectory samples, s (0.01).
    pub sample_dt: f64,
}

impl Default for CaseStudy {
    fn default() -> Self {
        Self {
            wheelbase: 2.5,
            ego_length: 5.0,
            ego_width: 2.0,
            obstacle_length: 5.0,
            obstacle_width: 2.0,
            obstacle_speed: 10.0,
            radius: 15.5,
            y_offset: 12.0,
            p: [2.0, 2.0],
            theta_p: 2.0,
            delta_max: 0.5,
            accel_max: 4.0,
            bound_gain: 1.0,
            bound_margin: 2e-3,
            v_des: 20.0,
            dt: 0.1,
            periods: 100,
            sample_dt: 0.01,
        }
    }
}

impl CaseStudy {
    /// Every number finite and in range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let positive = [
            ("wheelbase", self.wheelbase),
            ("ego_length", self.ego_length),
            ("ego_width", self.ego_width),
            ("obstacle_length", self.obstacle_length),
            ("obstacle_width", self.obstacle_width),
            ("radius", self.radius),
            ("p1", self.p[0]),
            ("p2", self.p[1]),
            ("theta_p", self.theta_p),
            ("delta_max", self.delta_max),
            ("accel_max", self.accel_max),
            ("bound_gain", self.bound_gain),
            ("dt", self.dt),
            ("sample_dt", self.sample_dt),
        ];
        for (field, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(ConfigError {
                    field,
                    value,
                    reason: "must be finite and > 0",
                });
            }
        }
        for (field, value) in [
            ("obstacle_speed", self.obstacle_speed),
            ("y_offset", self.y_offset),
            ("v_des", self.v_des),
        ] {
            if !value.is_finite() {
                return Err(ConfigError {
                    field,
                    value,
                    reason: "must be finite",
                });
            }
        }
        if !(self.bound_margin.is_finite() && (0.0..0.5).contains(&self.bound_margin)) {
            return Err(ConfigError {
                field: "bound_margin",
                value: self.bound_margin,
                reason: "must be in [0, 0.5)",
            });
        }
        if self.delta_max >= std::f64::consts::FRAC_PI_2 {
            return Err(ConfigError {
                field: "delta_max",
                value: self.delta_max,
                reason: "must be below pi/2 (tan blows up)",
            });
        }
        if self.sample_dt > self.dt {
            return Err(ConfigError {
                field: "sample_dt",
                value: self.sample_dt,
                reason: "must not exceed dt",
            });
        }
        Ok(())
    }

    /// The ego's dynamics.
    pub fn bicycle(&self) -> Bicycle {
        Bicycle {
            wheelbase: self.wheelbase,
        }
    }

    /// A preceding vehicle of the configured size.
    pub fn obstacle(&self, x0: f64, y0: f64, v: f64) -> Obstacle {
        Obstacle {
            x0,
            y0,
            vx: v,
            vy: 0.0,
            length: self.obstacle_length,
            width: self.obstacle_width,
        }
    }

    /// The disk barrier around `obstacle`.
    pub fn disk(&self, obstacle: Obstacle) -> DiskBarrier {
        DiskBarrier::new(obstacle, self.radius, self.y_offset)
    }

    /// The chain's gains `(p1, p2, ϑp)`.
    pub fn params(&self) -> HocbfParams {
        HocbfParams::new(self.p.to_vec(), self.theta_p)
    }

    /// An episode's grid: from `t = 0`, `periods` periods of `dt`, audited every `sample_dt`.
    pub fn grid(&self) -> EpisodeGrid {
        EpisodeGrid {
            t0: 0.0,
            dt: self.dt,
            periods: self.periods,
            sample_dt: self.sample_dt,
        }
    }

    /// The control bounds with their CBF gain.
    pub fn bounds(&self) -> ControlBounds {
        ControlBounds {
            lower: vec![-self.delta_max, -self.accel_max],
            upper: vec![self.delta_max, self.accel_max],
            gain: self.bound_gain,
            margin: self.bound_margin,
        }
    }
}
