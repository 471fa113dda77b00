//! Start families: where closed-loop episodes start, drawn inside the guarantee's start set. The
//! soak stresses the filter from them; `generate --starts wide` runs the expert from them, so
//! that the data cover the states the page and the soak put the car in.

use anyhow::bail;
use clap::ValueEnum;
use dcbf_core::prelude::CaseStudy;
use dcbf_core::rng::SimRng;
use dcbf_core::safety::Safety;
use dcbf_core::sampler::{Start, StartSampler};
use dcbf_core::scenario::Scenario;
use serde::Serialize;

/// Rejected draws in a row before a family is declared empty.
pub const MAX_REJECTIONS: usize = 100_000;
/// Rays in a row without a boundary before the boundary family gives up.
pub const MAX_RAYS: usize = 1_000;
/// How far a boundary ray is followed (in the units of `(px, py, θ, v)`).
pub const MAX_RAY: f64 = 256.0;
/// The bisection's final distance between the accepted and the rejected end.
pub const BISECTION_TOL: f64 = 1e-6;

/// Where the episodes start.
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Family {
    /// The default sampler's box: 20–45 m behind the vehicle, |py| ≤ 2 m, |θ| ≤ 0.1, 15–25 m/s.
    Behind,
    /// Beside the vehicle: 15 m behind to 10 m ahead of it, py 3.8–6.5 m, |θ| ≤ 0.3, 6–16 m/s.
    Beside,
    /// 6–25 m ahead of a faster vehicle (10–15 m/s), |py| ≤ 2 m, |θ| ≤ 0.1, 4–14 m/s.
    Ahead,
    /// On the boundary of the start set: a start of the others moved toward danger and bisected.
    Boundary,
    /// After a drag, as a visitor of the page leaves it: the vehicle anywhere from 40 m ahead of
    /// the ego to 40 m behind it, across the road (ego py − vehicle y in −10…6 m), at 0–20 m/s
    /// (the page's slider); the ego |θ| ≤ 0.1, 8–25 m/s.
    AfterDrag,
}

/// The soak's grid: every family but [`Family::AfterDrag`] (which `--families` can add).
pub const FAMILIES: [Family; 4] = [
    Family::Behind,
    Family::Beside,
    Family::Ahead,
    Family::Boundary,
];

impl Family {
    /// Every family, in the order of the soak's key indices.
    pub const ALL: [Family; 5] = [
        Family::Behind,
        Family::Beside,
        Family::Ahead,
        Family::Boundary,
        Family::AfterDrag,
    ];

    /// Its name in reports.
    pub fn name(self) -> &'static str {
        match self {
            Self::Behind => "behind",
            Self::Beside => "beside",
            Self::Ahead => "ahead",
            Self::Boundary => "boundary",
            Self::AfterDrag => "after-drag",
        }
    }

    /// The family's box as a sampler making one draw per call (the boundary family draws its
    /// bases from the other three).
    pub fn sampler(self, safety: &Safety) -> StartSampler {
        let base = StartSampler {
            max_draws: 1,
            safety: safety.clone(),
            ..StartSampler::default()
        };
        match self {
            Self::Behind | Self::Boundary => base,
            Self::Beside => StartSampler {
                gap: (-15.0, 10.0),
                py: (3.8, 6.5),
                theta: (-0.3, 0.3),
                v: (6.0, 16.0),
                v0: (8.0, 12.0),
                ..base
            },
            Self::Ahead => StartSampler {
                gap: (6.0, 25.0),
                py: (-2.0, 2.0),
                theta: (-0.1, 0.1),
                v: (4.0, 14.0),
                v0: (10.0, 15.0),
                ..base
            },
            Self::AfterDrag => StartSampler {
                gap: (-40.0, 40.0),
                py: (-10.0, 6.0),
                theta: (-0.1, 0.1),
                v: (8.0, 25.0),
                v0: (0.0, 20.0),
                ..base
            },
        }
    }
}

/// How a family's starts were drawn.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Draws {
    /// Starts kept.
    pub starts: usize,
    /// Draws outside the start set (for the boundary family: of its bases).
    pub rejected: usize,
    /// Boundary rays redrawn: no rejected point within 256 units, or the boundary met at `v < 0`.
    pub rays_redrawn: usize,
    /// Bisection steps of the boundary family.
    pub bisection_steps: usize,
    /// Summed distance in `(px, py, θ, v)` from the boundary starts' bases to them.
    pub ray_length: f64,
    /// Largest distance between a boundary start and the rejected end of its bracket.
    pub max_bracket: f64,
    /// Two-vehicle starts that kept the second vehicle.
    pub second_vehicle_added: usize,
    /// Two-vehicle starts whose second vehicle would have left the set (they keep one).
    pub second_vehicle_dropped: usize,
}

impl Draws {
    /// Adds `o`'s counts.
    pub fn add(&mut self, o: &Draws) {
        self.starts += o.starts;
        self.rejected += o.rejected;
        self.rays_redrawn += o.rays_redrawn;
        self.bisection_steps += o.bisection_steps;
        self.ray_length += o.ray_length;
        self.max_bracket = self.max_bracket.max(o.max_bracket);
        self.second_vehicle_added += o.second_vehicle_added;
        self.second_vehicle_dropped += o.second_vehicle_dropped;
    }
}

/// One start of `family`'s box inside the start set, counting the rejected draws.
pub fn draw(
    cs: &CaseStudy,
    sampler: &StartSampler,
    family: Family,
    rng: &mut SimRng,
    rejected: &mut usize,
) -> anyhow::Result<Start> {
    for _ in 0..MAX_REJECTIONS {
        match sampler.sample(cs, rng) {
            Some(s) => return Ok(s),
            None => *rejected += 1,
        }
    }
    bail!(
        "the {} family found no start in the start set in {MAX_REJECTIONS} draws",
        family.name()
    )
}

/// A start on the boundary of the start set: a base start of the behind, beside or ahead
/// family, a seeded ray in `(px, py, θ, v)` toward danger — its position part toward the
/// vehicle's disk (the direction to the disk's centre turned by up to ±0.3 rad, so that it
/// crosses the disk), a small random turn of the heading, and closing faster (faster from
/// behind, slower from ahead) — doubled out to a rejected point and bisected to within
/// [`BISECTION_TOL`]; the accepted end is kept.
pub fn boundary_start(
    cs: &CaseStudy,
    safety: &Safety,
    rng: &mut SimRng,
    draws: &mut Draws,
) -> anyhow::Result<Start> {
    let r = boundary_ray(cs, safety, rng, draws)?;
    let dist = |a: &[f64; 4], b: &[f64; 4]| {
        a.iter()
            .zip(b)
            .map(|(p, q)| (p - q) * (p - q))
            .sum::<f64>()
            .sqrt()
    };
    draws.ray_length += dist(&r.start.x, &r.base);
    draws.max_bracket = draws.max_bracket.max(dist(&r.start.x, &r.outside));
    Ok(r.start)
}

/// A boundary start with its ray: the base start it was moved from and the rejected end of the
/// last bisection bracket.
#[derive(Debug)]
pub struct BoundaryRay {
    /// The start kept (the accepted end).
    pub start: Start,
    /// The base start it was moved from.
    pub base: [f64; 4],
    /// The rejected end of the last bracket.
    pub outside: [f64; 4],
}

pub fn boundary_ray(
    cs: &CaseStudy,
    safety: &Safety,
    rng: &mut SimRng,
    draws: &mut Draws,
) -> anyhow::Result<BoundaryRay> {
    let bases = [Family::Behind, Family::Beside, Family::Ahead];
    for _ in 0..MAX_RAYS {
        let family = bases[(rng.next_u64() % 3) as usize];
        let s = draw(
            cs,
            &family.sampler(safety),
            family,
            rng,
            &mut draws.rejected,
        )?;
        let (cx, cy) = cs.disk(s.obstacle).centre_at(0.0);
        let turn = rng.uniform(-0.3, 0.3);
        let bearing = (cy - s.x[1]).atan2(cx - s.x[0]) + turn;
        let closing = if s.x[0] < s.obstacle.x0 { 1.0 } else { -1.0 };
        let mut d = [
            bearing.cos(),
            bearing.sin(),
            rng.uniform(-0.01, 0.01),
            closing * rng.uniform(0.1, 0.5),
        ];
        let norm = d.iter().map(|v| v * v).sum::<f64>().sqrt();
        d.iter_mut().for_each(|v| *v /= norm);
        let at = |l: f64| -> [f64; 4] { std::array::from_fn(|k| s.x[k] + l * d[k]) };
        let inside = |x: &[f64; 4]| {
            x[3] >= 0.0 && cs.check_start(safety, x, &s.u, &[s.obstacle], cs.p).is_ok()
        };
        let (mut lo, mut hi) = (0.0, 0.5);
        while hi <= MAX_RAY && inside(&at(hi)) {
            lo = hi;
            hi *= 2.0;
        }
        if hi > MAX_RAY {
            draws.rays_redrawn += 1;
            continue;
        }
        while hi - lo > BISECTION_TOL {
            let mid = 0.5 * (lo + hi);
            if inside(&at(mid)) {
                lo = mid;
            } else {
                hi = mid;
            }
            draws.bisection_steps += 1;
        }
        // A boundary met at v < 0 is the cars' domain (they drive forward), not the set's.
        if at(hi)[3] < 0.0 {
            draws.rays_redrawn += 1;
            continue;
        }
        return Ok(BoundaryRay {
            start: Start {
                x: at(lo),
                u: s.u,
                obstacle: s.obstacle,
            },
            base: s.x,
            outside: at(hi),
        });
    }
    bail!("the boundary family found no boundary on {MAX_RAYS} rays in a row")
}

/// The families of `generate --starts wide`, one period of the schedule episode `i` follows
/// (`WIDE[i % 20]`): behind 30 %, beside 20 %, on the boundary 20 %, ahead of a faster vehicle
/// 15 %, after a drag 15 %.
pub const WIDE: [Family; 20] = {
    use Family::*;
    [
        Behind, Beside, Boundary, Ahead, AfterDrag, Behind, Beside, Boundary, Behind, Ahead,
        AfterDrag, Behind, Beside, Boundary, Behind, Ahead, AfterDrag, Behind, Beside, Boundary,
    ]
};

/// `count` wide starts for the expert from `seed`: episode `i` of family `WIDE[i % 20]`, drawn
/// from its own stream (so a longer dataset begins with the shorter one), with the scenario
/// seed of the default sampler's convention.
pub fn wide(
    cs: &CaseStudy,
    safety: &Safety,
    count: usize,
    seed: u64,
) -> anyhow::Result<Vec<(Scenario, Family)>> {
    (0..count)
        .map(|i| {
            let family = WIDE[i % WIDE.len()];
            Ok((nth_start(cs, safety, family, seed, i)?, family))
        })
        .collect()
}

/// Start `i` of `family` for `seed`: drawn from its own stream, with the default sampler's
/// scenario seed `seed · 100000 + i`.
fn nth_start(
    cs: &CaseStudy,
    safety: &Safety,
    family: Family,
    seed: u64,
    i: usize,
) -> anyhow::Result<Scenario> {
    let mut rng = SimRng::new(
        dcbf_core::rng::SplitMix64::new(seed ^ (i as u64 + 1).wrapping_mul(0x9E37_79B9)).next_u64(),
    );
    let start = match family {
        Family::Boundary => boundary_start(cs, safety, &mut rng, &mut Draws::default())?,
        f => draw(cs, &f.sampler(safety), f, &mut rng, &mut 0)?,
    };
    Ok(Scenario::new(
        start,
        seed.wrapping_mul(100_000).wrapping_add(i as u64),
    ))
}

/// `count` starts of `family` from `seed`, start `i` from its own stream as in [`wide`], with
/// the default sampler's scenario seeds (`trainer scenarios --family`).
pub fn of_family(
    cs: &CaseStudy,
    safety: &Safety,
    family: Family,
    count: usize,
    seed: u64,
) -> anyhow::Result<Vec<Scenario>> {
    (0..count)
        .map(|i| nth_start(cs, safety, family, seed, i))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SafetyArgs;

    #[test]
    fn a_familys_starts_are_its_own_and_in_the_start_set() {
        let cs = CaseStudy::default();
        let safety = Safety::default();
        let beside = of_family(&cs, &safety, Family::Beside, 6, 7).unwrap();
        assert_eq!(beside.len(), 6);
        let sampler = Family::Beside.sampler(&safety);
        for s in &beside {
            let gap = s.start.x[0] - s.start.obstacle.x0;
            assert!((sampler.gap.0..=sampler.gap.1).contains(&gap), "{s:?}");
            assert!(
                (sampler.py.0..=sampler.py.1).contains(&s.start.x[1]),
                "{s:?}"
            );
            assert!(cs
                .check_start(&safety, &s.start.x, &s.start.u, &[s.start.obstacle], cs.p)
                .is_ok());
        }
        // Deterministic, a longer list begins with the shorter, another seed differs.
        let more = of_family(&cs, &safety, Family::Beside, 8, 7).unwrap();
        assert_eq!(format!("{:?}", &more[..6]), format!("{beside:?}"));
        let other = of_family(&cs, &safety, Family::Beside, 6, 8).unwrap();
        assert_ne!(format!("{other:?}"), format!("{beside:?}"));
        let edge = of_family(&cs, &safety, Family::Boundary, 2, 7).unwrap();
        assert!(edge.iter().all(|s| cs
            .check_start(&safety, &s.start.x, &s.start.u, &[s.start.obstacle], cs.p)
            .is_ok()));
    }

    #[test]
    fn boundary_starts_are_in_the_set_within_the_tolerance_of_a_rejected_point() {
        let cs = CaseStudy::default();
        for safety in [
            Safety::default(),
            SafetyArgs {
                barrier: crate::BarrierArg::Footprint,
                ..SafetyArgs::default()
            }
            .safety(),
        ] {
            let mut rng = SimRng::new(5);
            let mut draws = Draws::default();
            for _ in 0..4 {
                let r = boundary_ray(&cs, &safety, &mut rng, &mut draws).unwrap();
                let s = &r.start;
                let outside = r.outside;
                let gap = (0..4).map(|k| (s.x[k] - outside[k]).powi(2)).sum::<f64>();
                assert!(gap > 0.0 && gap.sqrt() <= BISECTION_TOL, "{r:?}");
                let ok = |x: &[f64; 4]| cs.check_start(&safety, x, &s.u, &[s.obstacle], cs.p);
                assert!(ok(&s.x).is_ok(), "{r:?}");
                assert!(ok(&outside).is_err(), "{r:?}");
                assert!(ok(&r.base).is_ok(), "{r:?}");
                // Toward danger: closer to the disk's centre than the base start.
                let (cx, cy) = cs.disk(s.obstacle).centre_at(0.0);
                let dist = |x: &[f64; 4]| (x[0] - cx).hypot(x[1] - cy);
                assert!(dist(&s.x) <= dist(&r.base), "{r:?}");
            }
            assert!(draws.bisection_steps >= 4 * 18, "{draws:?}");
        }
    }

    #[test]
    fn every_family_draws_starts_inside_the_start_set() {
        let cs = CaseStudy::default();
        let safety = Safety::default();
        let mut rng = SimRng::new(11);
        for family in Family::ALL {
            let mut rejected = 0;
            for _ in 0..5 {
                let s = match family {
                    Family::Boundary => {
                        boundary_start(&cs, &safety, &mut rng, &mut Draws::default()).unwrap()
                    }
                    f => draw(&cs, &f.sampler(&safety), f, &mut rng, &mut rejected).unwrap(),
                };
                assert!(cs
                    .check_start(&safety, &s.x, &s.u, &[s.obstacle], cs.p)
                    .is_ok());
                if family == Family::AfterDrag {
                    let b = &family.sampler(&safety);
                    assert!(s.obstacle.vx >= b.v0.0 && s.obstacle.vx < b.v0.1);
                }
            }
        }
    }

    #[test]
    fn wide_starts_follow_the_schedule_and_a_longer_run_begins_with_a_shorter_one() {
        let cs = CaseStudy::default();
        let safety = Safety::default();
        let long = wide(&cs, &safety, 25, 3).unwrap();
        let short = wide(&cs, &safety, 7, 3).unwrap();
        assert_eq!(&long[..7], &short[..]);
        for (i, (s, f)) in long.iter().enumerate() {
            assert_eq!(*f, WIDE[i % 20]);
            let st = &s.start;
            assert!(cs
                .check_start(&safety, &st.x, &st.u, &[st.obstacle], cs.p)
                .is_ok());
        }
        let share = |f: Family| WIDE.iter().filter(|&&g| g == f).count();
        assert_eq!(
            [
                Family::Behind,
                Family::Beside,
                Family::Boundary,
                Family::Ahead,
                Family::AfterDrag
            ]
            .map(share),
            [6, 4, 4, 3, 3]
        );
        assert_ne!(
            wide(&cs, &safety, 3, 4).unwrap(),
            wide(&cs, &safety, 3, 3).unwrap()
        );
    }
}
