//! Metrics of an episode and of a set of episodes (the paper's Table I and more).

use crate::geometry::{rects_overlap, Rect};
use serde::{Deserialize, Serialize};

/// One audited sample of a trajectory (every 0.01 s).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Time, s.
    pub t: f64,
    /// `(px, py, θ, v)`.
    pub x: [f64; 4],
    /// `(δ, a)`.
    pub u: [f64; 2],
    /// Centre of the first obstacle.
    pub obstacle: [f64; 2],
    /// Smallest `b` over the obstacles (the paper's disk around the ego's centre, in every
    /// barrier mode).
    pub b: f64,
    /// Smallest `b_q` over the barrier mode's items (the corners' for the footprint; `b` for
    /// the disk).
    #[serde(default)]
    pub b_items: f64,
    /// Whether the filter's QP had to be relaxed at this state (always false without a filter).
    pub relaxed: bool,
    /// The relaxation's slack (0 when solved).
    pub slack: f64,
    /// Which QP rows were active (dCBF rows first, then `δ ≤, δ ≥, a ≤, a ≥`), as a bit mask.
    pub active: u32,
}

impl Sample {
    /// The names of [`Self::row`]'s entries: the ten columns of every episode CSV, then the
    /// items' `b`, the relaxation flag (1 or 0) and its slack.
    pub const COLUMNS: [&'static str; 13] = [
        "t", "px", "py", "theta", "v", "delta", "a", "obs_x", "obs_y", "b", "b_items", "relaxed",
        "slack",
    ];

    /// The sample as numbers, in [`Self::COLUMNS`] order.
    pub fn row(&self) -> [f64; 13] {
        [
            self.t,
            self.x[0],
            self.x[1],
            self.x[2],
            self.x[3],
            self.u[0],
            self.u[1],
            self.obstacle[0],
            self.obstacle[1],
            self.b,
            self.b_items,
            f64::from(u8::from(self.relaxed)),
            self.slack,
        ]
    }
}

/// What a run of audited samples adds up to, folded one sample at a time: the one summary of a
/// bicycle episode's samples, behind [`EpisodeMetrics::from_samples`] and the page's per-round
/// readings.
#[derive(Clone, Debug, PartialEq)]
pub struct SampleTally {
    /// Samples folded.
    pub samples: usize,
    /// Smallest `b`, m² (+∞ before the first sample).
    pub min_b: f64,
    /// When, s.
    pub min_b_time: f64,
    /// Smallest `b_q` of the barrier mode's items, m².
    pub min_b_items: f64,
    /// Samples with `b < 0`.
    pub unsafe_samples: usize,
    /// Samples at which the ego's rectangle overlapped an obstacle's.
    pub contact_samples: usize,
    /// Samples at which the QP was relaxed.
    pub relaxed_samples: usize,
    /// Largest slack seen.
    pub max_slack: f64,
    /// Largest distance of `u` outside its bounds.
    pub max_bound_violation: f64,
}

impl Default for SampleTally {
    fn default() -> Self {
        Self {
            samples: 0,
            min_b: f64::INFINITY,
            min_b_time: 0.0,
            min_b_items: f64::INFINITY,
            unsafe_samples: 0,
            contact_samples: 0,
            relaxed_samples: 0,
            max_slack: 0.0,
            max_bound_violation: 0.0,
        }
    }
}

impl SampleTally {
    /// Folds `s`, with the obstacles' rectangles at its time and its control's distance outside
    /// the bounds.
    pub fn add(&mut self, s: &Sample, ego: EgoShape, obstacles: &[Rect], bound_violation: f64) {
        self.samples += 1;
        if s.b < self.min_b {
            self.min_b = s.b;
            self.min_b_time = s.t;
        }
        self.min_b_items = self.min_b_items.min(s.b_items);
        self.unsafe_samples += usize::from(s.b < 0.0);
        let ego_rect = ego.rect(&s.x);
        self.contact_samples += usize::from(obstacles.iter().any(|r| rects_overlap(&ego_rect, r)));
        self.relaxed_samples += usize::from(s.relaxed);
        self.max_slack = self.max_slack.max(s.slack);
        self.max_bound_violation = self.max_bound_violation.max(bound_violation);
    }
}

/// What one episode did.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    /// Smallest `b` over every sample, m².
    pub min_b: f64,
    /// Smallest `b_q` of the barrier mode's items over every sample, m² (= `min_b` for the disk).
    #[serde(default)]
    pub min_b_items: f64,
    /// Control periods that began with no backup law certifying the state (0 from a start in
    /// the guarantee's set, up to the integrator's error).
    #[serde(default)]
    pub uncertified_periods: usize,
    /// The lowest certificate, `min_q h_q / S_q` of the backup law in force, at a period's start
    /// (with the feasibility layer; `≥ −η = −0.01` up to the integrator's error).
    #[serde(default)]
    pub min_certificate: Option<f64>,
    /// When, s.
    pub min_b_time: f64,
    /// Whether the ego's and an obstacle's true rectangles overlapped at any sample.
    pub collided: bool,
    /// Samples at which the QP was relaxed.
    pub relaxed_samples: usize,
    /// Accepted integrator steps with a relaxed QP at one of their evaluations: with the
    /// audited samples, the trajectory's relaxations.
    #[serde(default)]
    pub relaxed_steps: usize,
    /// Right-hand-side evaluations with a relaxed QP, trial states of rejected steps included.
    pub relaxed_evals: usize,
    /// Largest slack seen.
    pub max_slack: f64,
    /// Largest distance of `u` outside its bounds.
    pub max_bound_violation: f64,
    /// Whether the overtake completed: the ego ahead of the first obstacle at the end by more
    /// than the two half-lengths.
    pub overtaken: bool,
    /// `px − obstacle x` at the end, m.
    pub final_gap: f64,
    /// Median wall time per control step, s (if the caller measured it).
    pub step_time_median: Option<f64>,
    /// 99th percentile of the wall time per control step, s.
    pub step_time_p99: Option<f64>,
    /// NMPC steps that fell back to the shifted previous plan (0 for the other controllers).
    pub fallbacks: usize,
    /// Why the episode stopped before its end, if it did (the plain neural ODE can steer `tan δ`
    /// to infinity and the integrator then cannot continue).
    pub diverged: Option<String>,
}

/// Aggregates over a set of episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SetMetrics {
    /// Number of episodes.
    pub episodes: usize,
    /// The paper's "Conser.": mean of the per-episode minima of `b`.
    pub conser_mean: f64,
    /// Their standard deviation.
    pub conser_std: f64,
    /// The paper's "Safety": the minimum of the per-episode minima.
    pub safety: f64,
    /// Episodes with a collision of the true rectangles.
    pub collisions: usize,
    /// Episodes whose trajectory had a relaxed QP (at an audited sample or in an accepted
    /// integrator step).
    pub relaxed_episodes: usize,
    /// Episodes whose controls left their bounds (by more than 1e-9).
    pub bound_violations: usize,
    /// Episodes that completed the overtake.
    pub overtakes: usize,
    /// Episodes that stopped early because the integration diverged.
    pub diverged: usize,
    /// Median of all step times, s.
    pub step_time_median: Option<f64>,
    /// 99th percentile of all step times, s.
    pub step_time_p99: Option<f64>,
}

/// The `q`-quantile (0..1) of `values` by the nearest-rank method; `None` if empty.
pub fn quantile(values: &[f64], q: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let rank = ((q * v.len() as f64).ceil() as usize).clamp(1, v.len());
    Some(v[rank - 1])
}

/// The mean, over the samples both paths have, of the distance between two paths of
/// `(px, py)` at the same instants, m (NaN if either is empty): a controller's deviation from
/// another's on the same start.
pub fn mean_distance(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    let n = a.len().min(b.len());
    if n == 0 {
        return f64::NAN;
    }
    a.iter()
        .zip(b)
        .map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
        .sum::<f64>()
        / n as f64
}

/// Sizes the metrics need: the ego's rectangle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EgoShape {
    /// Length, m (5).
    pub length: f64,
    /// Width, m (2).
    pub width: f64,
}

impl EgoShape {
    /// The ego's rectangle at `x = (px, py, θ, v)`.
    pub fn rect(&self, x: &[f64; 4]) -> Rect {
        Rect {
            cx: x[0],
            cy: x[1],
            heading: x[2],
            length: self.length,
            width: self.width,
        }
    }
}

impl EpisodeMetrics {
    /// Whether the trajectory had a relaxed QP: at an audited sample or in an accepted
    /// integrator step (relaxed trial states of rejected steps do not count).
    pub fn relaxed(&self) -> bool {
        self.relaxed_samples > 0 || self.relaxed_steps > 0
    }

    /// The metrics of `samples`, with the obstacles' rectangles at each sample from
    /// `obstacle_rects(t)`, the relaxation count from the integrator's right-hand side and the
    /// caller's step times.
    pub fn from_samples(
        samples: &[Sample],
        ego: EgoShape,
        obstacle_rects: impl Fn(f64) -> Vec<Rect>,
        obstacle_length: f64,
        bound_violation: impl Fn(&[f64; 2]) -> f64,
        relaxed_evals: usize,
        step_times: &[f64],
    ) -> Self {
        let mut tally = SampleTally::default();
        for s in samples {
            tally.add(s, ego, &obstacle_rects(s.t), bound_violation(&s.u));
        }
        let mut m = Self {
            min_b: tally.min_b,
            min_b_items: tally.min_b_items,
            uncertified_periods: 0,
            min_certificate: None,
            min_b_time: tally.min_b_time,
            collided: tally.contact_samples > 0,
            relaxed_samples: tally.relaxed_samples,
            relaxed_steps: 0,
            relaxed_evals,
            max_slack: tally.max_slack,
            max_bound_violation: tally.max_bound_violation,
            overtaken: false,
            final_gap: f64::NAN,
            step_time_median: quantile(step_times, 0.5),
            step_time_p99: quantile(step_times, 0.99),
            fallbacks: 0,
            diverged: None,
        };
        if let Some(last) = samples.last() {
            m.final_gap = last.x[0] - last.obstacle[0];
            m.overtaken = m.final_gap > (ego.length + obstacle_length) / 2.0;
        }
        m
    }
}

impl SetMetrics {
    /// Aggregates episodes; `step_times` are all the control steps' wall times.
    pub fn from_episodes(episodes: &[EpisodeMetrics], step_times: &[f64]) -> Self {
        let n = episodes.len();
        let mins: Vec<f64> = episodes.iter().map(|e| e.min_b).collect();
        let mean = mins.iter().sum::<f64>() / n.max(1) as f64;
        let var = if n > 1 {
            mins.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / (n - 1) as f64
        } else {
            0.0
        };
        Self {
            episodes: n,
            conser_mean: mean,
            conser_std: var.sqrt(),
            safety: mins.iter().copied().fold(f64::INFINITY, f64::min),
            collisions: episodes.iter().filter(|e| e.collided).count(),
            relaxed_episodes: episodes.iter().filter(|e| e.relaxed()).count(),
            bound_violations: episodes
                .iter()
                .filter(|e| e.max_bound_violation > 1e-9)
                .count(),
            overtakes: episodes.iter().filter(|e| e.overtaken).count(),
            diverged: episodes.iter().filter(|e| e.diverged.is_some()).count(),
            step_time_median: quantile(step_times, 0.5),
            step_time_p99: quantile(step_times, 0.99),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_distance_between_paths_is_over_the_samples_both_have() {
        let a = [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]];
        let b = [[0.0, 3.0], [1.0, 4.0]];
        assert!((mean_distance(&a, &b) - 3.5).abs() < 1e-12);
        assert!(mean_distance(&a, &[]).is_nan());
    }

    #[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
    fn quantiles_by_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(quantile(&v, 0.5), Some(50.0));
        assert_eq!(quantile(&v, 0.99), Some(99.0));
        assert_eq!(quantile(&v, 1.0), Some(100.0));
        assert_eq!(quantile(&[], 0.5), None);
        assert_eq!(quantile(&[3.0], 0.99), Some(3.0));
    }

    #[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
    fn a_tally_counts_what_the_episode_metrics_report() {
        let ego = EgoShape {
            length: 5.0,
            width: 2.0,
        };
        // The ego drives through a vehicle parked at x = 0: b < 0 and contact in the middle.
        let samples: Vec<Sample> = (0..11)
            .map(|k| {
                let px = -10.0 + 2.0 * f64::from(k);
                Sample {
                    t: 0.01 * f64::from(k),
                    x: [px, 0.0, 0.0, 20.0],
                    u: [0.0, if k == 3 { 6.5 } else { 0.0 }],
                    obstacle: [0.0, 0.0],
                    b: px * px - 49.0,
                    b_items: px * px - 50.0,
                    relaxed: k == 5,
                    slack: if k == 5 { 0.25 } else { 0.0 },
                    active: 0,
                }
            })
            .collect();
        let vehicle = Rect {
            cx: 0.0,
            cy: 0.0,
            heading: 0.0,
            length: 5.0,
            width: 2.0,
        };
        let violation = |u: &[f64; 2]| (u[1].abs() - 6.0).max(0.0);
        let mut tally = SampleTally::default();
        for s in &samples {
            tally.add(s, ego, &[vehicle], violation(&s.u));
        }
        // |px| < 7 at px = -6 ... 6 (7 samples); rectangles overlap for |px| < 5 (5 samples).
        assert_eq!(tally.samples, 11);
        assert_eq!(tally.unsafe_samples, 7);
        assert_eq!(tally.contact_samples, 5);
        assert_eq!((tally.min_b, tally.min_b_time), (-49.0, 0.05));
        assert_eq!(tally.min_b_items, -50.0);
        assert_eq!((tally.relaxed_samples, tally.max_slack), (1, 0.25));
        assert_eq!(tally.max_bound_violation, 0.5);
        let m =
            EpisodeMetrics::from_samples(&samples, ego, |_| vec![vehicle], 5.0, violation, 0, &[]);
        assert!(m.collided);
        assert_eq!((m.min_b, m.min_b_time, m.min_b_items), (-49.0, 0.05, -50.0));
        assert_eq!((m.relaxed_samples, m.max_slack), (1, 0.25));
        assert_eq!(m.max_bound_violation, 0.5);
        assert!(m.overtaken && m.final_gap == 10.0);
    }

    #[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
    fn set_metrics_follow_the_papers_definitions() {
        let ep = |min_b: f64, collided: bool| EpisodeMetrics {
            min_b,
            min_b_items: min_b,
            uncertified_periods: 0,
            min_certificate: None,
            min_b_time: 0.0,
            collided,
            relaxed_samples: 0,
            relaxed_steps: 0,
            relaxed_evals: 0,
            max_slack: 0.0,
            max_bound_violation: 0.0,
            overtaken: !collided,
            final_gap: 0.0,
            step_time_median: None,
            step_time_p99: None,
            fallbacks: 0,
            diverged: None,
        };
        let set = SetMetrics::from_episodes(&[ep(1.0, false), ep(3.0, false), ep(-2.0, true)], &[]);
        assert!((set.conser_mean - 2.0 / 3.0).abs() < 1e-12);
        assert!(
            (set.conser_std
                - (((1.0f64 - 2.0 / 3.0).powi(2)
                    + (3.0f64 - 2.0 / 3.0).powi(2)
                    + (-2.0f64 - 2.0 / 3.0).powi(2))
                    / 2.0)
                    .sqrt())
            .abs()
                < 1e-12
        );
        assert_eq!(set.safety, -2.0);
        assert_eq!(set.collisions, 1);
        assert_eq!(set.overtakes, 2);
    }
}
