use super::*;
use crate::integrator::Dopri5Options;
use crate::sampler::StartSampler;

fn sim(controller: Controller, noise: f64) -> Simulation {
    let cs = CaseStudy::default();
    let start = StartSampler::default().sample_many(&cs, 7, 1).remove(0);
    Simulation::new(
        SimConfig {
            case: cs,
            lidar: LidarConfig {
                noise,
                ..LidarConfig::default()
            },
            method: Method::SAFE_FIXED,
            controller,
            safety: Default::default(),
        },
        &Scenario::new(start, 7),
        ReferenceSpec::Random,
    )
    .unwrap()
}

#[test]
fn sensing_early_changes_nothing() {
    let (mut a, mut b) = (sim(Controller::Dcbf, 0.4), sim(Controller::Dcbf, 0.4));
    for _ in 0..5 {
        a.step().unwrap();
        b.step().unwrap();
        b.sense().unwrap();
        let early = b.scan().to_vec();
        b.sense().unwrap();
        assert_eq!(b.scan(), early.as_slice(), "a second call casts nothing");
        assert_ne!(
            a.scan(),
            early.as_slice(),
            "a still shows the last period's scan"
        );
        a.sense().unwrap();
        assert_eq!(a.scan(), early.as_slice());
    }
    let mut c = sim(Controller::Dcbf, 0.4);
    for _ in 0..6 {
        c.step().unwrap();
    }
    b.step().unwrap();
    assert_eq!(c.samples(), b.samples());
    assert_eq!(c.scan(), b.scan());
}

#[test]
fn a_moved_obstacle_moves_its_disk_the_scan_and_the_samples() {
    let mut s = sim(Controller::Dcbf, 0.0);
    s.step().unwrap();
    let (t, x) = (s.time(), s.state()[..4].to_vec());
    let before = s.scan().to_vec();
    // 8 m straight ahead of the ego: inside the disk.
    let (c, sn) = (x[2].cos(), x[2].sin());
    let (ox, oy) = (x[0] + 8.0 * c, x[1] + 8.0 * sn);
    s.move_obstacle(0, t, ox, oy).unwrap();
    assert_eq!(s.obstacles()[0].centre_at(t), (ox, oy));
    let b = s.barrier_at(&x, t);
    let want = (8.0 * c).powi(2) + (12.0 - 8.0 * sn).powi(2) - 15.5 * 15.5;
    assert!((b - want).abs() < 1e-9, "{b} vs {want}");
    assert!(b < 0.0);
    assert_ne!(before, s.scan(), "the LiDAR sees the moved vehicle at once");
    let rear = 8.0 - 2.5 / c;
    assert!(
        (s.scan()[0] - rear).abs() < 1e-9,
        "ray 0 hits its rear at {rear} m"
    );
    // Inside the unsafe set the dCBF still answers (relaxed or not) and the loop goes on.
    for _ in 0..5 {
        s.step().unwrap();
    }
    let last = s.samples().last().unwrap();
    assert!(last.b.is_finite() && last.x.iter().all(|v| v.is_finite()));
    let (ox, oy) = s.obstacles()[0].centre_at(last.t);
    assert_eq!(last.obstacle, [ox, oy]);
    assert!(s.samples().iter().any(|q| q.b < 0.0));
}

/// Checks a kept QP against an independent solve: the rows as they were held (a loosened
/// row at its loosened bound), all hard, projected from `y`, give the filter's `ŷ`; every
/// row holds at `ŷ` and the active ones are tight.
fn check_view(v: &QpView) {
    use crate::qp::{DenseQp, QpProblem, QpSolution, QpSolver, QpStatus, RowKind};
    let n = v.y.len();
    assert_eq!(n, 2);
    let g: Vec<f64> = v.rows.iter().flat_map(|r| r.g.clone()).collect();
    let h: Vec<f64> = v.rows.iter().map(|r| r.loosened.unwrap_or(r.h)).collect();
    let kinds = vec![RowKind::Hard; h.len()];
    let weights = [1.0, 1.0];
    let p = QpProblem {
        weights: &weights,
        y: &v.y,
        g: &g,
        h: &h,
        kinds: &kinds,
    };
    let mut sol = QpSolution::default();
    if let Err(e) = DenseQp::new().solve(&p, &mut sol) {
        panic!("{e:?}: {v:#?}");
    }
    assert_eq!(sol.status, QpStatus::Solved);
    let scale = 1.0 + v.yhat.iter().fold(0.0_f64, |m, x| m.max(x.abs()));
    for j in 0..n {
        assert!(
            (sol.yhat[j] - v.yhat[j]).abs() < 1e-6 * scale,
            "{:?} vs {:?}",
            sol.yhat,
            v.yhat
        );
    }
    for (r, &hi) in v.rows.iter().zip(&h) {
        let lhs = r.g[0] * v.yhat[0] + r.g[1] * v.yhat[1];
        let tol = 1e-7 * (1.0 + hi.abs() + r.g[0].abs() * scale + r.g[1].abs() * scale);
        assert!(lhs <= hi + tol, "{r:?}: {lhs} > {hi}");
        if r.active {
            assert!(lhs >= hi - tol, "active {r:?} not tight: {lhs} < {hi}");
        }
    }
}

#[test]
fn kept_qp_views_are_the_qps_the_filter_solved() {
    use crate::filter::RowRole;
    let mut s = sim(Controller::Dcbf, 0.4);
    assert!(
        s.qp_view_at(f64::INFINITY).is_none(),
        "none kept by default"
    );
    s.keep_qp_views(25);
    for _ in 0..6 {
        s.step().unwrap();
    }
    assert_eq!(s.views.len(), 25);
    let samples = s.samples();
    for (t, v) in &s.views {
        let sample = samples.iter().find(|q| (q.t - t).abs() < 1e-12).unwrap();
        assert_eq!(sample.relaxed, v.slack.is_some());
        let mask = v
            .rows
            .iter()
            .enumerate()
            .filter(|(_, r)| r.active)
            .fold(0u32, |m, (i, _)| m | (1 << i.min(31)));
        assert_eq!(mask, sample.active);
        check_view(v);
    }
    assert!(s.views.iter().any(|(_, v)| v
        .rows
        .iter()
        .any(|r| matches!(r.role, RowRole::Feasibility { .. }))));
    // The rows in the filter's order: the items' dCBF rows, the four bounds, the rest the
    // certificate's.
    let (_, v) = s.qp_view_at(f64::INFINITY).unwrap();
    let items = s.filter().rows.items.len();
    assert_eq!(v.rows[0].role, RowRole::Barrier { item: 0 });
    assert_eq!(
        v.rows[items].role,
        RowRole::Bound {
            control: 0,
            upper: true
        }
    );
    assert_eq!(
        v.rows[items + 3].role,
        RowRole::Bound {
            control: 1,
            upper: false
        }
    );
    assert_eq!(v.rows.len(), items + 4 + s.filter().feasibility_rows);
    // A vehicle dropped onto the car: the answer is relaxed, and the kept QP says by how
    // much each loosened row was held.
    let (t, x) = (s.time(), s.state()[..4].to_vec());
    let mut now = None;
    'drops: for dx in [0.0, 3.0, 6.0, -3.0, 10.0] {
        for dy in [12.0, 9.0, 6.0, 3.0, 0.0] {
            s.move_obstacle(0, t, x[0] + dx, x[1] + dy).unwrap();
            let a = s.audit_now().unwrap();
            if a.relaxed {
                now = Some(a);
                break 'drops;
            }
        }
    }
    let now = now.expect("some drop onto the car relaxes its QP");
    let (tv, v) = s.qp_view_at(t).unwrap();
    assert_eq!(tv, t);
    assert_eq!(v.slack, Some(now.slack));
    assert!(v.rows.iter().any(|r| r.loosened.is_some_and(|l| l > r.h)));
    assert!(v
        .rows
        .iter()
        .all(|r| r.loosened.is_none() || !matches!(r.role, RowRole::Bound { .. })));
    check_view(v);
    s.keep_qp_views(3);
    assert_eq!(s.views.len(), 3);
}

#[test]
fn the_driver_and_held_references_follow_their_commands() {
    let cs = CaseStudy::default();
    let start = StartSampler::default().sample_many(&cs, 7, 1).remove(0);
    let cfg = |controller| SimConfig {
        case: cs.clone(),
        lidar: LidarConfig::default(),
        method: Method::Rk4 { substeps: 10 },
        controller,
        safety: Default::default(),
    };
    let scenario = Scenario::new(start, 7);
    let mut s =
        Simulation::new(cfg(Controller::NeuralOde), &scenario, ReferenceSpec::Driver).unwrap();
    let (d0, a0) = (s.state()[4], s.state()[5]);
    s.drive([0.3, -1.0]).unwrap();
    s.step().unwrap();
    // u̇ = y: the commanded rates for the whole period.
    assert!(
        (s.state()[4] - (d0 + 0.03)).abs() < 1e-12,
        "{:?}",
        s.state()
    );
    assert!((s.state()[5] - (a0 - 0.1)).abs() < 1e-12, "{:?}", s.state());
    // Let go of the steering: δ decays as e^{−2t} (RK4, 10 steps: to 1e-9).
    s.drive([0.0, -1.0]).unwrap();
    let d1 = s.state()[4];
    s.step().unwrap();
    assert!((s.state()[4] - d1 * (-0.2_f64).exp()).abs() < 1e-9);
    // Bad commands, and commands to a policy's episode, are errors that change nothing.
    let before = s.state().to_vec();
    assert!(s.drive([f64::NAN, 0.0]).is_err());
    let mut z =
        Simulation::new(cfg(Controller::NeuralOde), &scenario, ReferenceSpec::Zero).unwrap();
    let err = z.drive([0.1, 0.0]).unwrap_err().to_string();
    assert!(err.contains("neither the driver's"), "{err}");
    assert_eq!(s.state(), &before[..]);
    // A held rate: `0` is `y = 0` (δ stays where the driver left it), not a return to rest.
    let mut h =
        Simulation::new(cfg(Controller::NeuralOde), &scenario, ReferenceSpec::Held).unwrap();
    h.drive([0.3, 0.0]).unwrap();
    h.step().unwrap();
    let held = h.state()[4];
    assert!((held - (d0 + 0.03)).abs() < 1e-12, "{:?}", h.state());
    h.drive([0.0, 0.5]).unwrap();
    h.step().unwrap();
    assert_eq!(h.state()[4], held);
    assert!(
        (h.state()[5] - (a0 + 0.05)).abs() < 1e-12,
        "{:?}",
        h.state()
    );
    // Through the filter the same command is kept inside the bounds' rates.
    let mut f = Simulation::new(cfg(Controller::Dcbf), &scenario, ReferenceSpec::Driver).unwrap();
    f.drive([50.0, 0.0]).unwrap();
    for _ in 0..10 {
        f.step().unwrap();
        assert!(f.state()[4] <= cs.delta_max + 1e-9, "{:?}", f.state());
    }
}

#[test]
fn theta_p_and_the_gains_can_be_set_and_given_back() {
    use crate::policy::{Kind, ModelConfig, Policy};
    let cs = CaseStudy::default();
    let start = StartSampler::default().sample_many(&cs, 7, 1).remove(0);
    let policy = Policy::random(ModelConfig::default_shape(Kind::Dcbf), 3).unwrap();
    let mut s = Simulation::new(
        SimConfig {
            case: cs.clone(),
            lidar: LidarConfig::default(),
            method: Method::Rk4 { substeps: 1 },
            controller: Controller::Dcbf,
            safety: Default::default(),
        },
        &Scenario::new(start, 7),
        ReferenceSpec::Policy(Box::new(policy)),
    )
    .unwrap();
    s.step().unwrap();
    let head = s.gains().1;
    s.set_theta_p(Some(head + 1.5)).unwrap();
    s.step().unwrap();
    assert_eq!(
        s.gains().1,
        head + 1.5,
        "the fixed value replaces the head's"
    );
    s.set_theta_p(None).unwrap();
    s.step().unwrap();
    assert_ne!(s.gains().1, head + 1.5, "the head's again");
    for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(s.set_theta_p(Some(bad)).is_err());
        assert!(s.set_gains([bad, 2.0]).is_err());
    }
    s.set_gains([1.0, 3.0]).unwrap();
    s.step().unwrap();
    assert_eq!(s.gains().0, [1.0, 3.0]);
    // Without a head: the case study's ϑp unless fixed.
    let mut r = sim(Controller::Dcbf, 0.0);
    r.set_theta_p(Some(4.0)).unwrap();
    r.step().unwrap();
    assert_eq!(r.gains().1, 4.0);
    r.set_theta_p(None).unwrap();
    assert_eq!(r.gains().1, cs.theta_p);
}

#[test]
fn the_audit_now_changes_nothing_and_sees_a_drop_at_once() {
    let (mut a, mut b) = (sim(Controller::Dcbf, 0.4), sim(Controller::Dcbf, 0.4));
    for _ in 0..4 {
        a.step().unwrap();
        b.step().unwrap();
        let now = b.audit_now().unwrap();
        assert_eq!((now.t, now.x.to_vec()), (b.time(), b.state()[..4].to_vec()));
        b.audit_now().unwrap();
    }
    a.step().unwrap();
    b.step().unwrap();
    assert_eq!(a.samples(), b.samples());
    let (t, x) = (b.time(), b.state()[..4].to_vec());
    b.move_obstacle(0, t, x[0] + 6.0, x[1]).unwrap();
    let now = b.audit_now().unwrap();
    assert!(now.b < 0.0 && now.b == b.barrier_at(&x, t));
    assert_eq!(now.obstacle, [x[0] + 6.0, x[1]]);
}

#[test]
fn a_new_speed_keeps_the_centre() {
    let mut s = sim(Controller::NeuralOde, 0.0);
    s.step().unwrap();
    let t = s.time();
    let c = s.obstacles()[0].centre_at(t);
    s.set_obstacle_speed(0, t, 3.0).unwrap();
    assert_eq!(s.obstacles()[0].centre_at(t), c);
    assert_eq!(s.obstacles()[0].vx, 3.0);
    s.step().unwrap();
    let (x1, _) = s.obstacles()[0].centre_at(s.time());
    assert!((x1 - c.0 - 0.3).abs() < 1e-12);
}

#[test]
fn bad_live_changes_are_errors_and_change_nothing() {
    let mut s = sim(Controller::Dcbf, 0.1);
    let o = s.obstacles().to_vec();
    let scan = s.scan().to_vec();
    assert!(s.move_obstacle(0, 0.0, f64::NAN, 0.0).is_err());
    assert!(s.move_obstacle(0, f64::INFINITY, 0.0, 0.0).is_err());
    assert!(s.move_obstacle(1, 0.0, 0.0, 0.0).is_err());
    assert!(s.set_obstacle_speed(0, 0.0, f64::NEG_INFINITY).is_err());
    assert!(s.set_noise(1.5).is_err());
    assert!(s.set_noise(f64::NAN).is_err());
    assert!(s.set_method(Method::Rk4 { substeps: 0 }).is_err());
    assert_eq!(s.obstacles(), o.as_slice());
    assert_eq!(s.scan(), scan.as_slice());
    assert_eq!(s.lidar().config().noise, 0.1);
    assert_eq!(s.cfg.method, Method::SAFE_FIXED);
    s.step().unwrap();
}

#[test]
fn noise_and_method_change_live() {
    let mut s = sim(Controller::Dcbf, 0.0);
    let clean = s.scan().to_vec();
    s.set_noise(0.4).unwrap();
    assert_eq!(s.lidar().config().noise, 0.4);
    assert!(s.scan().iter().zip(&clean).all(|(n, c)| n <= c));
    assert_ne!(s.scan(), clean.as_slice());
    s.set_method(Method::Dopri5(Dopri5Options::default()))
        .unwrap();
    s.step().unwrap();
    s.set_noise(0.0).unwrap();
    s.set_method(Method::SAFE_FIXED).unwrap();
    s.step().unwrap();
    assert_eq!(s.samples().len(), 21);
}

#[test]
fn every_named_reference_parses_and_nothing_else_does() {
    for name in ReferenceSpec::NAMED {
        assert!(ReferenceSpec::named(name).is_some(), "{name}");
    }
    assert!(matches!(
        ReferenceSpec::named("saturate-right"),
        Some(ReferenceSpec::Saturating(s)) if s == -1.0
    ));
    for bad in [
        "",
        "Adversarial",
        "saturating-left",
        "model:x",
        "driver",
        "held",
    ] {
        assert!(ReferenceSpec::named(bad).is_none(), "{bad}");
    }
}

#[test]
fn the_expert_reference_reaches_the_experts_control_by_each_periods_end() {
    let cs = CaseStudy::default();
    let start = StartSampler::default().sample_many(&cs, 3, 1).remove(0);
    let scenario = Scenario::new(start, 3);
    let cfg = |controller, safety| SimConfig {
        case: cs.clone(),
        lidar: LidarConfig::default(),
        method: Method::Dopri5(Dopri5Options::default()),
        controller,
        safety,
    };
    // Unfiltered (u̇ = y): the control at each period's end is an independent expert's solve
    // from the period's start, fed the same states.
    let mut sim = Simulation::new(
        cfg(Controller::NeuralOde, Safety::default()),
        &scenario,
        ReferenceSpec::Expert,
    )
    .unwrap();
    let mut expert = Nmpc::new(NmpcConfig::default(), cs.clone()).unwrap();
    for _ in 0..30 {
        let z = sim.state().to_vec();
        let want = expert
            .solve(
                [z[0], z[1], z[2], z[3]],
                [z[4], z[5]],
                &scenario.obstacles(),
                sim.time(),
            )
            .unwrap()
            .u;
        sim.step().unwrap();
        let u = &sim.state()[4..6];
        for m in 0..2 {
            assert!((u[m] - want[m]).abs() < 1e-9, "{u:?} against {want:?}");
        }
    }
    // Through the dCBF filter with the feasibility rows: the expert kept safe.
    let mut filtered = Simulation::new(
        cfg(Controller::Dcbf, Safety::default()),
        &scenario,
        ReferenceSpec::Expert,
    )
    .unwrap();
    filtered.run().unwrap();
    let m = filtered.metrics();
    assert!(m.min_b >= -1e-3, "{m:?}");
    assert_eq!(m.relaxed_samples, 0, "{m:?}");
    // A named reference like the others.
    assert!(matches!(
        ReferenceSpec::named("expert"),
        Some(ReferenceSpec::Expert)
    ));
}
