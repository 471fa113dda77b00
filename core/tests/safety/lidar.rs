//! Integration tests of the LiDAR simulator: known answers, grazing, range, obstacles, a
//! brute-force cross-check, the noise model and input errors.

use dcbf_core::lidar::*;
use dcbf_core::rng::SimRng;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

fn lidar() -> Lidar {
    Lidar::new(LidarConfig::default()).unwrap()
}

fn noisy_lidar(noise: f64) -> Lidar {
    Lidar::new(LidarConfig {
        noise,
        ..LidarConfig::default()
    })
    .unwrap()
}

fn car(cx: f64, cy: f64, heading: f64) -> Rect {
    Rect {
        cx,
        cy,
        heading,
        length: 5.0,
        width: 2.0,
    }
}

fn scan(lidar: &Lidar, pose: [f64; 3], rects: &[Rect]) -> Vec<f64> {
    let mut out = vec![f64::NAN; lidar.config().rays];
    lidar.scan(pose, rects, &mut out).unwrap();
    out
}

fn assert_close(found: f64, expected: f64, tol: f64, what: &str) {
    assert!(
        (found - expected).abs() <= tol,
        "{what}: found {found}, expected {expected} (tol {tol})"
    );
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn known_answers_straight_ahead_back_and_sides() {
    let l = lidar();
    let d = scan(&l, [-20.0, 0.0, 0.0], &[car(0.0, 0.0, 0.0)]);
    assert_close(d[0], 17.5, 1e-12, "ray 0 hits the rear bumper");
    assert_eq!(d[50], 30.0, "ray 50 points away");
    assert_eq!(d[25], 30.0, "ray 25 (+90°) misses");
    assert_eq!(d[75], 30.0, "ray 75 (-90°) misses");
    assert!(d.iter().all(|&x| x > 17.0 && x <= 30.0));
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn known_answers_ego_heading_rotates_the_rays() {
    let l = lidar();
    let d = scan(&l, [-20.0, 0.0, FRAC_PI_2], &[car(0.0, 0.0, 0.0)]);
    assert_close(d[75], 17.5, 1e-12, "ray 75 now points along +x");
    assert_eq!(d[0], 30.0, "ray 0 now points along +y");
    assert_eq!(d[25], 30.0);
    assert_eq!(d[50], 30.0);
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn known_answers_rotated_rectangle() {
    let l = lidar();
    let d = scan(&l, [-20.0, 0.0, 0.0], &[car(0.0, 0.0, FRAC_PI_2)]);
    assert_close(d[0], 19.0, 1e-12, "side of the crosswise car at x = -1");
    // Heading π is the same set as heading 0.
    let d = scan(&l, [-20.0, 0.0, 0.0], &[car(0.0, 0.0, PI)]);
    assert_close(d[0], 17.5, 1e-12, "car turned around");
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn endpoint_is_origin_plus_distance_along_the_ray() {
    let l = lidar();
    let pose = [-20.0, 3.0, FRAC_PI_2];
    let (x, y) = l.endpoint(pose, 75, 17.5);
    assert_close(x, -2.5, 1e-12, "x");
    assert_close(y, 3.0, 1e-12, "y");
    let (x, y) = l.endpoint(pose, 0, 2.0);
    assert_close(x, -20.0, 1e-12, "x");
    assert_close(y, 5.0, 1e-12, "y");
    // k is taken modulo rays.
    assert_eq!(l.endpoint(pose, 175, 17.5), l.endpoint(pose, 75, 17.5));
    // Endpoints of a scan lie on the struck rectangle's boundary.
    let d = scan(&l, [-20.0, 0.0, 0.03], &[car(0.0, 0.0, 0.0)]);
    assert!(d[99] < 30.0);
    let (x, _) = l.endpoint([-20.0, 0.0, 0.03], 99, d[99]);
    assert_close(x, -2.5, 1e-9, "ray 99 ends on the rear bumper");
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn grazing_an_edge_hits_and_just_outside_misses() {
    let l = lidar();
    let rect = [car(0.0, 0.0, 0.0)];
    // Ray 0 runs exactly along the edge y = 1, through the corners (-2.5, 1) and (2.5, 1).
    assert_eq!(scan(&l, [-20.0, 1.0, 0.0], &rect)[0], 17.5);
    assert_eq!(scan(&l, [-20.0, -1.0, 0.0], &rect)[0], 17.5);
    // 1e-9 outside misses, 1e-9 inside hits.
    assert_eq!(scan(&l, [-20.0, 1.0 + 1e-9, 0.0], &rect)[0], 30.0);
    assert_eq!(scan(&l, [-20.0, -1.0 - 1e-9, 0.0], &rect)[0], 30.0);
    assert_eq!(scan(&l, [-20.0, 1.0 - 1e-9, 0.0], &rect)[0], 17.5);
    // Every distance is a number.
    assert!(scan(&l, [-20.0, 1.0, 0.0], &rect)
        .iter()
        .all(|d| d.is_finite()));
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn out_of_range_reports_range_and_just_inside_hits() {
    let l = lidar();
    // Near side at x = 30.5.
    let far = [car(33.0, 0.0, 0.0)];
    assert!(scan(&l, [0.0, 0.0, 0.0], &far).iter().all(|&d| d == 30.0));
    // Near side at x = 30 - 1e-9.
    let near_side = 30.0 - 1e-9;
    let edge = [car(near_side + 2.5, 0.0, 0.0)];
    let d = scan(&l, [0.0, 0.0, 0.0], &edge);
    assert!(d[0] < 30.0, "found {}", d[0]);
    assert_close(d[0], near_side, 1e-12, "just within range");
    assert!(d[1..].iter().all(|&x| x == 30.0));
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn ego_inside_or_on_a_rectangle_gives_zero_everywhere() {
    let l = lidar();
    let rects = [car(50.0, 50.0, 0.0), car(0.3, -0.2, 0.7)];
    assert!(scan(&l, [0.0, 0.0, 1.0], &rects).iter().all(|&d| d == 0.0));
    // On the boundary (rear and front bumper centres, a corner): every zero is +0.
    for origin in [[-2.5, 0.0], [2.5, 0.0], [2.5, -1.0]] {
        let d = scan(&l, [origin[0], origin[1], 0.0], &[car(0.0, 0.0, 0.0)]);
        assert!(d.iter().all(|x| x.to_bits() == 0), "{origin:?}: {d:?}");
    }
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn nearest_hit_wins_and_far_only_rays_see_the_far_one() {
    let l = lidar();
    let near = Rect {
        cx: 10.0,
        cy: 0.0,
        heading: 0.0,
        length: 4.0,
        width: 2.0,
    };
    let far = Rect {
        cx: 20.0,
        cy: 0.0,
        heading: 0.0,
        length: 4.0,
        width: 10.0,
    };
    let side = Rect {
        cx: 0.0,
        cy: 10.0,
        heading: 0.0,
        length: 2.0,
        width: 2.0,
    };
    let d = scan(&l, [0.0, 0.0, 0.0], &[far, side, near]);
    assert_close(d[0], 8.0, 1e-12, "ray 0: the near one");
    let a1 = TAU / 100.0;
    assert_close(d[1], 8.0 / a1.cos(), 1e-12, "ray 1 still hits the near one");
    let a3 = 3.0 * TAU / 100.0;
    assert!(8.0 * a3.tan() > 1.0, "ray 3 passes above the near one");
    assert_close(d[3], 18.0 / a3.cos(), 1e-12, "ray 3: only the far one");
    assert_close(d[25], 9.0, 1e-12, "ray 25: the side one");
    assert_eq!(d[50], 30.0);
    // The order of the rectangles does not matter.
    for order in [[near, far, side], [side, near, far], [far, near, side]] {
        assert_eq!(scan(&l, [0.0, 0.0, 0.0], &order), d);
    }
}

/// Whether the point `t` along the ray from `pose` at `angle` lies in one of `rects`
/// (a point-in-rectangle test in each rectangle's frame).
fn inside_at(pose: [f64; 3], angle: f64, t: f64, rects: &[Rect]) -> bool {
    let (x, y) = (pose[0] + t * angle.cos(), pose[1] + t * angle.sin());
    rects.iter().any(|r| {
        let (s, c) = r.heading.sin_cos();
        let (qx, qy) = (x - r.cx, y - r.cy);
        let (lx, ly) = (qx * c + qy * s, -qx * s + qy * c);
        lx.abs() <= 0.5 * r.length && ly.abs() <= 0.5 * r.width
    })
}

/// The first grid point `t = i·step`, `i` in `first..=last`, inside one of `rects`.
fn march_grid(
    pose: [f64; 3],
    angle: f64,
    rects: &[Rect],
    step: f64,
    first: i64,
    last: i64,
) -> Option<f64> {
    (first..=last)
        .map(|i| i as f64 * step)
        .find(|&t| inside_at(pose, angle, t, rects))
}

/// Distance to the first grid point `t = i·1e-3 ≤ range` inside a rectangle, or `None`.
/// Each rectangle is marched only over the `t` where the ray is within its circumscribed
/// circle (the grid is the same, so this equals a march over all of `[0, range]`).
fn march(pose: [f64; 3], angle: f64, range: f64, rects: &[Rect]) -> Option<f64> {
    const STEP: f64 = 1e-3;
    let (ux, uy) = (angle.cos(), angle.sin());
    let n_max = (range / STEP).floor() as i64;
    let mut best: Option<f64> = None;
    for r in rects {
        let (dx, dy) = (pose[0] - r.cx, pose[1] - r.cy);
        let radius = 0.5 * r.length.hypot(r.width) + 1e-6;
        // |d + t·u|² = radius²  ⇔  t² + 2(d·u)t + |d|² − radius² = 0.
        let (bq, cq) = (dx * ux + dy * uy, dx * dx + dy * dy - radius * radius);
        let disc = bq * bq - cq;
        if disc < 0.0 {
            continue;
        }
        let first = (((-bq - disc.sqrt()) / STEP).floor() as i64 - 1).max(0);
        let last = (((-bq + disc.sqrt()) / STEP).ceil() as i64 + 1).min(n_max);
        if let Some(t) = march_grid(pose, angle, std::slice::from_ref(r), STEP, first, last) {
            best = Some(best.map_or(t, |b: f64| b.min(t)));
        }
    }
    best
}

/// A hit at `d` that the 1e-3 march stepped over (a chord shorter than the step near a
/// corner) is confirmed by a 1e-7 march just after `d`.
fn sliver_confirmed(pose: [f64; 3], angle: f64, d: f64, rects: &[Rect]) -> bool {
    let first = ((d - 1e-6) / 1e-7).floor() as i64;
    march_grid(pose, angle, rects, 1e-7, first, first + 10_010).is_some()
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn brute_force_march_agrees_on_random_scenes() {
    let l = lidar();
    let range = l.config().range;
    let mut rng = SimRng::new(20_240_601);
    let mut out = vec![0.0; 100];
    let (mut hits, mut misses, mut inside, mut slivers) = (0usize, 0usize, 0usize, 0usize);
    for scene in 0..2000 {
        let pose = [
            rng.uniform(-50.0, 50.0),
            rng.uniform(-50.0, 50.0),
            rng.uniform(-PI, PI),
        ];
        let count = 1 + (rng.next_u64() % 3) as usize;
        let mut rects = [car(0.0, 0.0, 0.0); 3];
        for r in rects.iter_mut().take(count) {
            *r = Rect {
                cx: pose[0] + rng.uniform(-30.0, 30.0),
                cy: pose[1] + rng.uniform(-30.0, 30.0),
                heading: rng.uniform(-PI, PI),
                length: rng.uniform(1.0, 8.0),
                width: rng.uniform(0.5, 4.0),
            };
        }
        let rects = &rects[..count];
        l.scan(pose, rects, &mut out).unwrap();
        for (k, &d) in out.iter().enumerate() {
            let angle = pose[2] + TAU * k as f64 / 100.0;
            let ctx = format!("scene {scene} ray {k}: scan {d}, {pose:?} {rects:?}");
            assert!((0.0..=range).contains(&d), "{ctx}");
            match march(pose, angle, range, rects) {
                // The march's first inside point is at most one step after the first touch.
                Some(t) if (d - t).abs() <= 2e-3 => {
                    if t == 0.0 {
                        inside += 1;
                    } else {
                        hits += 1;
                    }
                }
                None if d == range => misses += 1,
                // Otherwise the scan must report an earlier touch that the march stepped over.
                march => {
                    assert!(d < march.unwrap_or(range), "march {march:?}, {ctx}");
                    assert!(
                        sliver_confirmed(pose, angle, d, rects),
                        "march {march:?}, {ctx}"
                    );
                    slivers += 1;
                }
            }
        }
    }
    // The scenes exercise hits, misses and an ego inside a rectangle; stepped-over slivers
    // are rare.
    assert!(
        hits > 10_000 && misses > 10_000 && inside > 100 && slivers < 20,
        "{hits} {misses} {inside} {slivers}"
    );
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn noise_stays_within_the_band_and_replays_the_draws() {
    let l = noisy_lidar(0.4);
    let clean = lidar();
    let pose = [-20.0, 0.5, 0.1];
    let rects = [car(0.0, 0.0, 0.0), car(-10.0, 8.0, 1.0)];
    let d = scan(&clean, pose, &rects);
    let mut rng = SimRng::new(3);
    let mut out = vec![0.0; 100];
    for _ in 0..50 {
        let mut replay = rng.clone();
        l.scan_noisy(pose, &rects, &mut rng, &mut out).unwrap();
        for k in 0..100 {
            assert!(
                out[k] <= d[k] && out[k] >= (d[k] - 12.0).max(0.0),
                "ray {k}: noisy {} clean {}",
                out[k],
                d[k]
            );
            // One draw per ray in ray order, uniform in [0, 0.4·30).
            let expected = (d[k] - replay.uniform(0.0, 12.0)).max(0.0);
            assert_eq!(out[k].to_bits(), expected.to_bits(), "ray {k}");
        }
        // Exactly `rays` draws were consumed.
        assert_eq!(replay.next_u64(), rng.clone().next_u64());
    }
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn noise_mean_reduction_is_a_fifth_of_the_range() {
    let l = noisy_lidar(0.4);
    let mut rng = SimRng::new(11);
    let mut out = vec![0.0; 100];
    let (mut sum, mut n) = (0.0, 0usize);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for _ in 0..200 {
        l.scan_noisy([1.0, 2.0, 0.3], &[], &mut rng, &mut out)
            .unwrap();
        for &x in &out {
            let reduction = 30.0 - x;
            sum += reduction;
            n += 1;
            lo = lo.min(reduction);
            hi = hi.max(reduction);
        }
    }
    let mean = sum / n as f64;
    assert!((mean - 6.0).abs() < 0.2, "mean reduction {mean}");
    assert!(lo >= 0.0 && hi < 12.0 && hi > 11.5 && lo < 0.5, "{lo} {hi}");
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn noise_is_seeded_same_seed_same_scan_different_seed_differs() {
    let l = noisy_lidar(0.4);
    let pose = [-20.0, 0.0, 0.0];
    let rects = [car(0.0, 0.0, 0.0)];
    let run = |seed: u64| {
        let mut rng = SimRng::new(seed);
        let mut out = vec![0.0; 100];
        let mut all = Vec::new();
        for _ in 0..3 {
            l.scan_noisy(pose, &rects, &mut rng, &mut out).unwrap();
            all.extend(out.iter().map(|x| x.to_bits()));
        }
        all
    };
    assert_eq!(run(42), run(42));
    assert_ne!(run(42), run(43));
    // Consecutive scans of one stream differ.
    let a = run(42);
    assert_ne!(a[..100], a[100..200]);
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn zero_noise_is_the_clean_scan_and_draws_nothing() {
    let l = noisy_lidar(0.0);
    let pose = [-20.0, 0.5, 0.2];
    let rects = [car(0.0, 0.0, 0.0), car(5.0, -6.0, 2.0)];
    let clean = scan(&l, pose, &rects);
    let mut rng = SimRng::new(9);
    let untouched = rng.clone();
    let mut out = vec![0.0; 100];
    l.scan_noisy(pose, &rects, &mut rng, &mut out).unwrap();
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&out), bits(&clean));
    assert_eq!(rng.next_u64(), untouched.clone().next_u64());
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn noisy_distances_clamp_at_zero() {
    let l = noisy_lidar(0.4);
    // The bumper is 0.5 m ahead: most reductions exceed it.
    let pose = [-3.0, 0.0, 0.0];
    let rects = [car(0.0, 0.0, 0.0)];
    let d = scan(&l, pose, &rects);
    assert_close(d[0], 0.5, 1e-12, "clean distance");
    let mut rng = SimRng::new(5);
    let mut out = vec![0.0; 100];
    let mut zeros = 0;
    for _ in 0..20 {
        l.scan_noisy(pose, &rects, &mut rng, &mut out).unwrap();
        assert!(out
            .iter()
            .all(|&x| x >= 0.0 && x.to_bits() != (-0.0f64).to_bits()));
        if out[0] == 0.0 {
            zeros += 1;
        }
    }
    assert!(zeros >= 15, "ray 0 clamped {zeros} times out of 20");
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn bad_config_is_a_typed_error() {
    let bad = |c: LidarConfig| Lidar::new(c).unwrap_err();
    let base = LidarConfig::default();
    assert!(base.validate().is_ok());
    assert_eq!(
        bad(LidarConfig {
            rays: 0,
            ..base.clone()
        }),
        LidarError::InvalidRays {
            value: 0,
            max: MAX_RAYS
        }
    );
    assert!(matches!(
        bad(LidarConfig {
            rays: usize::MAX,
            ..base.clone()
        }),
        LidarError::InvalidRays {
            value: usize::MAX,
            ..
        }
    ));
    for range in [f64::NAN, 0.0, -1.0, f64::INFINITY] {
        let e = bad(LidarConfig {
            range,
            ..base.clone()
        });
        assert!(
            matches!(e, LidarError::InvalidConfig { field: "range", value, .. } if value.to_bits() == range.to_bits()),
            "{e:?}"
        );
    }
    for noise in [1.5, -0.1, f64::NAN, f64::INFINITY] {
        let e = bad(LidarConfig {
            noise,
            ..base.clone()
        });
        assert!(
            matches!(e, LidarError::InvalidConfig { field: "noise", value, .. } if value.to_bits() == noise.to_bits()),
            "{e:?}"
        );
    }
    // The boundaries of the noise interval are accepted.
    for noise in [0.0, 1.0] {
        assert!(Lidar::new(LidarConfig {
            noise,
            ..base.clone()
        })
        .is_ok());
    }
    let msg = bad(LidarConfig {
        noise: 1.5,
        ..base.clone()
    })
    .to_string();
    assert!(msg.contains("noise") && msg.contains("1.5"), "{msg}");
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn bad_scan_input_is_a_typed_error_and_leaves_everything_untouched() {
    let l = noisy_lidar(0.4);
    let good = car(0.0, 0.0, 0.0);
    let mut out = vec![-7.0; 100];
    let mut rng = SimRng::new(1);
    let untouched = rng.clone();

    for (i, field) in ["px", "py", "theta"].into_iter().enumerate() {
        let mut pose = [-20.0, 0.0, 0.0];
        pose[i] = f64::NAN;
        let e = l.scan(pose, &[good], &mut out).unwrap_err();
        assert!(
            matches!(e, LidarError::InvalidPose { field: f, .. } if f == field),
            "{e:?}"
        );
        let e = l.scan_noisy(pose, &[good], &mut rng, &mut out).unwrap_err();
        assert!(matches!(e, LidarError::InvalidPose { .. }), "{e:?}");
    }

    type Edit = fn(&mut Rect, f64);
    let edits: [(&str, Edit); 5] = [
        ("cx", |r, v| r.cx = v),
        ("cy", |r, v| r.cy = v),
        ("heading", |r, v| r.heading = v),
        ("length", |r, v| r.length = v),
        ("width", |r, v| r.width = v),
    ];
    for (field, edit) in edits {
        for value in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut bad = good;
            edit(&mut bad, value);
            let e = l
                .scan([-20.0, 0.0, 0.0], &[good, bad], &mut out)
                .unwrap_err();
            assert!(
                matches!(e, LidarError::InvalidRect { index: 1, field: f, reason: "must be finite", .. } if f == field),
                "{field} = {value}: {e:?}"
            );
            let e = l
                .scan_noisy([-20.0, 0.0, 0.0], &[bad], &mut rng, &mut out)
                .unwrap_err();
            assert!(
                matches!(e, LidarError::InvalidRect { index: 0, .. }),
                "{e:?}"
            );
        }
    }
    for (field, edit) in &edits[3..] {
        for value in [0.0, -0.0, -2.0] {
            let mut bad = good;
            edit(&mut bad, value);
            let e = l.scan([-20.0, 0.0, 0.0], &[bad], &mut out).unwrap_err();
            assert!(
                matches!(e, LidarError::InvalidRect { index: 0, field: f, reason: "must be > 0", .. } if f == *field),
                "{field} = {value}: {e:?}"
            );
        }
    }

    for len in [0, 99, 101] {
        let mut short = vec![0.0; len];
        assert_eq!(
            l.scan([-20.0, 0.0, 0.0], &[good], &mut short),
            Err(LidarError::OutputLength {
                expected: 100,
                found: len
            })
        );
        assert_eq!(
            l.scan_noisy([-20.0, 0.0, 0.0], &[good], &mut rng, &mut short),
            Err(LidarError::OutputLength {
                expected: 100,
                found: len
            })
        );
    }

    // Nothing was written and nothing was drawn.
    assert!(out.iter().all(|&x| x == -7.0));
    assert_eq!(rng.next_u64(), untouched.clone().next_u64());
    // The same input without the defects works.
    l.scan([-20.0, 0.0, 0.0], &[good], &mut out).unwrap();
    assert_close(out[0], 17.5, 1e-12, "good input");
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn single_ray_and_odd_ray_counts_work() {
    let one = Lidar::new(LidarConfig {
        rays: 1,
        ..LidarConfig::default()
    })
    .unwrap();
    assert_eq!(
        scan(&one, [-20.0, 0.0, 0.0], &[car(0.0, 0.0, 0.0)]),
        vec![17.5]
    );
    let seven = Lidar::new(LidarConfig {
        rays: 7,
        range: 100.0,
        noise: 0.0,
    })
    .unwrap();
    let d = scan(&seven, [-20.0, 0.0, PI], &[car(0.0, 0.0, 0.0)]);
    assert_eq!(d.len(), 7);
    assert_eq!(d[0], 100.0, "ray 0 points away from the car");
    assert!(d[1..].iter().all(|&x| x == 100.0));
}

#[wasm_bindgen_test::wasm_bindgen_test(unsupported = test)]
fn overflowing_offsets_are_misses_not_nan() {
    let l = lidar();
    // Both offsets 1e308 − (−1e308) overflow to ∞ (and ∞·sin(0) would be NaN).
    let far = car(1e308, 1e308, 0.0);
    let pose = [-1e308, -1e308, 0.0];
    let d = scan(&l, pose, &[far, car(-1e308, -1e308 + 1e293, 0.0)]);
    assert!(d.iter().all(|&x| x == 30.0), "{d:?}");
    let d = scan(&l, pose, &[far]);
    assert!(d.iter().all(|&x| x == 30.0), "{d:?}");
    // A car at an exactly representable offset next to the far one is still seen.
    let d = scan(
        &l,
        [-1e308, 0.0, 0.0],
        &[car(1e308, 0.0, 0.0), car(-1e308, 10.0, 0.0)],
    );
    assert_close(d[25], 9.0, 1e-12, "the near car is still seen");
    assert_eq!(d[0], 30.0);
}
