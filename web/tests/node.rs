//! The bindings under wasm32 in Node (and natively where no error crosses): construction from the
//! shipped models, stepping, live changes, the barrier modes, bad input, an obstacle dropped
//! inside the unsafe set.
//!
//! A `JsError` can only be built inside JavaScript, so the tests of bad input run under wasm32
//! only.

use dcbf_web::{Models, SafetyFilter, Simulation, CAR_DCBF, CAR_NODE};
use wasm_bindgen_test::wasm_bindgen_test;

const NODE_JSON: &[u8] = include_bytes!("../../www/models/node/model.json");
const NODE_WEIGHTS: &[u8] = include_bytes!("../../www/models/node/model.safetensors");
const DCBF_JSON: &[u8] = include_bytes!("../../www/models/dcbf/model.json");
const DCBF_WEIGHTS: &[u8] = include_bytes!("../../www/models/dcbf/model.safetensors");

/// The project's tolerance on `b`, m² (`docs/guarantee.md`, section 6).
const SAFE: f64 = -1e-3;

fn models() -> Models {
    Models::new(NODE_JSON, NODE_WEIGHTS, DCBF_JSON, DCBF_WEIGHTS)
        .unwrap_or_else(|_| panic!("the shipped models load"))
}

fn run_for(sim: &mut Simulation, seconds: f64) {
    let end = sim.time() + seconds;
    while sim.time() < end - 1e-9 {
        assert!(sim.step(0.25).ok().unwrap() > 0);
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn filters_and_reports_the_chain() {
    let mut f = SafetyFilter::new(0.0, 0.0, 10.0, 2.0).ok().unwrap();
    let out = f
        .filter(&[-30.0, 0.0, 0.0, 20.0], &[0.0, 0.0], 0.0, &[0.0, 4.0])
        .ok()
        .unwrap();
    assert_eq!(out.len(), 3);
    assert!(out.iter().all(|v| v.is_finite()));
    // The bound row ȧ ≤ k (a_max − a) = 4 holds.
    assert!(out[1] <= 4.0 + 1e-9);
    let psi = f.psi();
    assert_eq!(psi.len(), 3);
    assert!(psi[0] > 0.0);
}

/// The page's story at the paper's 40 % noise: from the same start the dCBF car stays safe and
/// the neural ODE's minimum `b` is lower (with the shipped models it enters the disk).
#[wasm_bindgen_test(unsupported = test)]
fn the_shipped_models_drive_both_cars_and_only_the_dcbf_stays_safe() {
    let models = models();
    for (seed, solver) in [(1.0, "dopri5"), (3.0, "fixed")] {
        let mut sim = Simulation::new(&models, seed).ok().unwrap();
        sim.set_noise(0.4).ok().unwrap();
        sim.set_solver(solver).ok().unwrap();
        sim.set_speed(20.0).ok().unwrap();
        assert_eq!((sim.car_count(), sim.rays(), sim.time()), (2, 100, 0.0));
        run_for(&mut sim, 10.0);
        assert!((sim.time() - 10.0).abs() < 1e-9);
        assert!(sim.sim_time() - sim.time() < 0.1 + 1e-9);
        let min_b = sim.min_barriers();
        assert!(min_b[CAR_DCBF] >= SAFE, "{solver}: dCBF min b {}", min_b[1]);
        assert!(min_b[CAR_NODE] < min_b[CAR_DCBF], "{solver}: {min_b:?}");
        assert!(min_b[CAR_NODE] < 0.0, "{solver}: {min_b:?}");
        // Every reading has its documented shape and finite values.
        for (v, len) in [
            (sim.poses(), 8),
            (sim.controls(), 4),
            (sim.barriers(), 2),
            (sim.qp(), 8),
            (sim.obstacle(), 5),
            (sim.disk(), 3),
            (sim.scan(1.0).ok().unwrap(), 100),
            (sim.ray_ends(0.0).ok().unwrap(), 200),
            (sim.min_item_barriers(), 2),
            (sim.contacts(), 4),
            (sim.items(), 16),
            (sim.item_disk(), 3),
            (sim.active_rows(), 3),
        ] {
            assert_eq!(v.len(), len);
            assert!(v.iter().all(|x| x.is_finite()), "{v:?}");
        }
        let u = sim.controls();
        let bounds = sim.bounds();
        assert!(u[2].abs() <= bounds[0] + 1e-9 && u[3].abs() <= bounds[1] + 1e-9);
        let history = sim.history(1.0, 2.0).ok().unwrap();
        assert_eq!(
            history.len(),
            201 * 5,
            "2 s of 0.01 s samples, 5 numbers each"
        );
        assert_eq!(sim.step_times(1.0).ok().unwrap().len(), 100);
        assert!(sim.car_error(0.0).ok().unwrap().is_none());
    }
}

/// The page's default is the footprint: four corner rows, kept outside the enlarged disk
/// √(15.5² + 2.5²) = 15.70 m around the paper's disk centre; the toggle restarts the same start
/// with the centre's one row and the paper's disk, and back.
#[wasm_bindgen_test(unsupported = test)]
fn the_barrier_toggle_restarts_the_same_start_with_the_other_rows() {
    let models = models();
    let mut sim = Simulation::new(&models, 1.0).ok().unwrap();
    assert_eq!(sim.barrier(), "footprint");
    sim.set_speed(5.0).ok().unwrap();
    run_for(&mut sim, 1.0);
    let disk = sim.disk();
    let item_disk = sim.item_disk();
    assert_eq!(&item_disk[..2], &disk[..2], "the same centre");
    assert!((item_disk[2] - (15.5f64 * 15.5 + 2.5 * 2.5).sqrt()).abs() < 1e-12);
    assert!((disk[2] - 15.5).abs() < 1e-12);
    // The four items are the rectangle's corners: front-left, front-right, rear-left, rear-right.
    let (items, pose) = (sim.items(), sim.poses());
    let corner = |k: usize| [items[4 * k], items[4 * k + 1]];
    let dist = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    assert!((dist(corner(0), corner(1)) - 2.0).abs() < 1e-9, "width");
    assert!((dist(corner(0), corner(2)) - 5.0).abs() < 1e-9, "length");
    let centre = [
        (corner(0)[0] + corner(3)[0]) / 2.0,
        (corner(0)[1] + corner(3)[1]) / 2.0,
    ];
    assert!(dist(centre, [pose[4], pose[5]]) < 1e-9);
    let ahead = pose[6].cos() * (corner(0)[0] - pose[4]) + pose[6].sin() * (corner(0)[1] - pose[5]);
    assert!((ahead - 2.5).abs() < 1e-9, "front-left first: {ahead}");
    for k in 0..4 {
        // b_q = |corner − centre|² − R'².
        let d = dist(corner(k), [item_disk[0], item_disk[1]]);
        assert!((items[4 * k + 2] - (d * d - item_disk[2] * item_disk[2])).abs() < 1e-6);
        assert!(items[4 * k + 3] == 0.0 || items[4 * k + 3] == 1.0);
    }
    let active = sim.active_rows();
    let active_items = (0..4).filter(|k| items[4 * k + 3] == 1.0).count();
    assert_eq!(active[0], active_items as f64);
    let f = sim.feasibility();
    assert_eq!(f.len(), 4);
    assert!(
        f[0] >= 0.0 && f[1] >= 0.0 && f[2] == 0.0,
        "certified: {f:?}"
    );
    assert!(!sim.backup_law().is_empty());

    let start = |sim: &Simulation| (sim.poses(), sim.obstacle());
    sim.set_barrier("disk").ok().unwrap();
    assert_eq!((sim.barrier(), sim.time()), ("disk".to_string(), 0.0));
    let disk_start = start(&sim);
    let items = sim.items();
    assert_eq!(items.len(), 4, "one item: the centre");
    assert_eq!(&items[..2], &sim.poses()[4..6]);
    assert_eq!(sim.item_disk(), sim.disk());
    assert_eq!(sim.items()[2], sim.barriers()[1]);
    // Choosing the current mode changes nothing; the other one restarts the same start.
    run_for(&mut sim, 0.5);
    let t = sim.time();
    assert!(t > 0.0);
    sim.set_barrier("disk").ok().unwrap();
    assert_eq!(sim.time(), t);
    sim.set_barrier("footprint").ok().unwrap();
    assert_eq!(sim.time(), 0.0);
    assert_eq!(start(&sim), disk_start);
    // A new seed keeps the mode.
    sim.reset(7.0).ok().unwrap();
    assert_eq!(sim.barrier(), "footprint");
    let times = dcbf_web::time_control_periods_in(&models, "disk", "dcbf", "dopri5", 0.4, 1.0, 5.0)
        .ok()
        .unwrap();
    assert_eq!(times.len(), 5);
}

/// The footprint's promise, from the page's starts at the paper's 40 % noise: the dCBF car's
/// rectangle never touches the vehicle's (every 0.01 s sample), its corners stay outside their
/// disk and its QP is never relaxed; the neural ODE's contact shows the check sees contacts.
#[wasm_bindgen_test(unsupported = test)]
fn in_footprint_mode_the_dcbf_car_never_touches_the_vehicle() {
    let models = models();
    let mut node_contacts = 0.0;
    for seed in [1.0, 2.0, 5.0] {
        let mut sim = Simulation::new(&models, seed).ok().unwrap();
        sim.set_noise(0.4).ok().unwrap();
        sim.set_speed(20.0).ok().unwrap();
        let mut corner_active = 0;
        while sim.time() < 10.0 - 1e-9 {
            sim.step(0.05).ok().unwrap();
            corner_active += usize::from(sim.active_rows()[0] > 0.0);
        }
        let (contacts, min_items, qp) = (sim.contacts(), sim.min_item_barriers(), sim.qp());
        eprintln!(
            "seed {seed}, footprint: contacts {contacts:?}, min b_q {min_items:?}, min b {:?},              qp {qp:?}, feasibility {:?}, frames with an active corner row {corner_active}",
            sim.min_barriers(),
            sim.feasibility()
        );
        assert_eq!(contacts[2], 0.0, "seed {seed}: dCBF contacts");
        assert!(min_items[1] >= SAFE, "seed {seed}: {min_items:?}");
        assert!(sim.min_barriers()[1] >= SAFE);
        assert_eq!(qp[4 + 2], 0.0, "seed {seed}: relaxed samples");
        assert_eq!(
            sim.feasibility()[2],
            0.0,
            "seed {seed}: uncertified periods"
        );
        node_contacts += contacts[0];
    }
    assert!(node_contacts > 0.0, "the neural ODE touches the vehicle");
}

#[wasm_bindgen_test(unsupported = test)]
fn the_same_seed_gives_the_same_round_and_noise_changes_the_lidar() {
    let models = models();
    let round = |noise: f64| {
        let mut sim = Simulation::new(&models, 5.0).ok().unwrap();
        sim.set_noise(noise).ok().unwrap();
        sim.set_speed(5.0).ok().unwrap();
        run_for(&mut sim, 3.0);
        (sim.poses(), sim.scan(0.0).ok().unwrap())
    };
    assert_eq!(round(0.4), round(0.4));
    let (clean, noisy) = (round(0.0).1, round(0.4).1);
    assert_ne!(clean, noisy);
    // The toggle itself casts the LiDAR again at once (also while paused).
    let mut sim = Simulation::new(&models, 5.0).ok().unwrap();
    let before = sim.scan(1.0).ok().unwrap();
    sim.set_noise(0.6).ok().unwrap();
    assert_ne!(before, sim.scan(1.0).ok().unwrap());
    sim.set_noise(0.0).ok().unwrap();
    assert_eq!(before, sim.scan(1.0).ok().unwrap());
}

/// Dropping the preceding vehicle right in front of the cars puts them inside the disk: the
/// page sees `b < 0` at once, the dCBF answers (relaxed or not), nothing panics, and the round
/// goes on; a new seed starts a clean round.
#[wasm_bindgen_test(unsupported = test)]
fn an_obstacle_dropped_inside_the_unsafe_set_is_handled() {
    let models = models();
    let mut sim = Simulation::new(&models, 3.0).ok().unwrap();
    sim.set_speed(5.0).ok().unwrap();
    run_for(&mut sim, 1.0);
    let p = sim.poses();
    sim.set_obstacle(p[4] + 8.0, p[5]).ok().unwrap();
    let o = sim.obstacle();
    assert!((o[0] - p[4] - 8.0).abs() < 1e-9 && (o[1] - p[5]).abs() < 1e-9);
    let b = sim.barriers();
    assert!(b[CAR_DCBF] < 0.0, "the dCBF car is inside the disk: {b:?}");
    let scan = sim.scan(1.0).ok().unwrap();
    assert!(
        scan.iter().any(|&d| d < 8.0),
        "the LiDAR sees the drop at once"
    );
    // The dCBF's answer to the new scene, before the next period: its status is shown at once.
    let qp = sim.qp();
    eprintln!("qp after the drop: {qp:?}");
    assert!(qp[4] == 0.0 || qp[4] == 1.0, "{qp:?}");
    // The front corners are inside their disk, and the item readings follow the drop at once.
    let items = sim.items();
    assert!(items[2] < 0.0 && items[4 + 2] < 0.0, "{items:?}");
    assert_eq!(sim.contacts()[3], 0.0, "8 m ahead is not a contact yet");
    run_for(&mut sim, 2.0);
    assert!(sim.min_barriers()[CAR_DCBF] < 0.0);
    assert!(sim.poses().iter().all(|v| v.is_finite()));
    assert!(sim.car_error(1.0).ok().unwrap().is_none());
    let qp = sim.qp();
    eprintln!("qp 2 s after the drop: {qp:?}, b {:?}", sim.barriers());
    assert!(qp.iter().all(|v| v.is_finite()) && qp[4 + 1] >= 0.0);
    sim.set_obstacle_speed(0.0).ok().unwrap();
    run_for(&mut sim, 1.0);
    sim.reset(4.0).ok().unwrap();
    assert_eq!((sim.time(), sim.seed()), (0.0, 4.0));
    assert!(sim.min_barriers().iter().all(|&b| b > 0.0));
}

#[wasm_bindgen_test(unsupported = test)]
fn the_ghost_runs_the_nmpc_expert_and_the_benchmark_times_periods() {
    let models = models();
    let mut sim = Simulation::new(&models, 6.0).ok().unwrap();
    sim.set_ghost(true).ok().unwrap();
    assert_eq!(sim.car_count(), 3);
    sim.set_speed(5.0).ok().unwrap();
    run_for(&mut sim, 1.0);
    assert!(sim.min_barriers()[2] > 0.0);
    sim.set_ghost(false).ok().unwrap();
    assert_eq!((sim.car_count(), sim.time()), (2, 0.0));
    let times = dcbf_web::time_control_periods(&models, "dcbf", "dopri5", 0.4, 1.0, 20.0)
        .ok()
        .unwrap();
    assert_eq!(times.len(), 20);
    assert!(times.iter().all(|t| t.is_finite() && *t >= 0.0));
}

#[cfg(target_arch = "wasm32")]
mod bad_input {
    use super::*;
    use wasm_bindgen::JsValue;

    /// The message of a `JsError`.
    fn message<T>(r: Result<T, wasm_bindgen::JsError>) -> String {
        match r {
            Ok(_) => panic!("expected an error"),
            Err(e) => format!("{:?}", JsValue::from(e)),
        }
    }

    #[wasm_bindgen_test]
    fn bad_model_files_are_js_errors_that_say_why() {
        let truncated = &DCBF_WEIGHTS[..DCBF_WEIGHTS.len() / 2];
        let m = message(Models::new(NODE_JSON, NODE_WEIGHTS, DCBF_JSON, truncated));
        assert!(m.contains("dCBF model"), "{m}");
        let m = message(Models::new(
            b"{not json",
            NODE_WEIGHTS,
            DCBF_JSON,
            DCBF_WEIGHTS,
        ));
        assert!(m.contains("neural ODE model"), "{m}");
        let m = message(Models::new(
            DCBF_JSON,
            DCBF_WEIGHTS,
            DCBF_JSON,
            DCBF_WEIGHTS,
        ));
        assert!(m.contains("expected Node"), "{m}");
        let m = message(Models::new(
            NODE_JSON,
            NODE_WEIGHTS,
            DCBF_JSON,
            NODE_WEIGHTS,
        ));
        assert!(m.contains("dCBF model"), "{m}");
        let m = message(Simulation::from_scenario(
            &models(),
            b"{\"scenarios\": []}",
            None,
        ));
        assert!(m.contains("no scenario"), "{m}");
    }

    #[wasm_bindgen_test]
    fn non_finite_and_out_of_range_arguments_are_js_errors_and_change_nothing() {
        let models = models();
        let mut sim = Simulation::new(&models, 1.0).ok().unwrap();
        sim.step(0.3).ok().unwrap();
        let (poses, obstacle, scan) = (sim.poses(), sim.obstacle(), sim.scan(0.0).ok().unwrap());
        for m in [
            message(sim.step(f64::NAN)),
            message(sim.step(-1.0)),
            message(sim.set_obstacle(f64::NAN, 0.0)),
            message(sim.set_obstacle(0.0, f64::INFINITY)),
            message(sim.set_obstacle_speed(f64::NAN)),
            message(sim.set_obstacle_speed(-3.0)),
            message(sim.set_noise(f64::NAN)),
            message(sim.set_noise(0.61 + 1.0)),
            message(sim.set_speed(0.0)),
            message(sim.set_speed(f64::INFINITY)),
            message(sim.set_solver("euler")),
            message(sim.set_barrier("circle")),
            message(sim.set_barrier("")),
            message(sim.reset(f64::NAN)),
            message(sim.reset(-1.0)),
            message(sim.reset(1.5)),
            message(sim.scan(2.0)),
            message(sim.scan(f64::NAN)),
            message(sim.history(0.0, f64::NAN)),
            message(Simulation::new(&models, f64::INFINITY)),
            message(dcbf_web::time_control_periods(
                &models, "dcbf", "dopri5", 0.4, 1.0, 0.0,
            )),
            message(dcbf_web::time_control_periods(
                &models, "nmpc", "dopri5", 0.4, 1.0, 10.0,
            )),
            message(dcbf_web::time_control_periods_in(
                &models, "Disk", "dcbf", "dopri5", 0.4, 1.0, 10.0,
            )),
        ] {
            assert!(m.contains("must be"), "{m}");
        }
        assert_eq!(sim.poses(), poses);
        assert_eq!(sim.obstacle(), obstacle);
        assert_eq!(sim.scan(0.0).ok().unwrap(), scan);
        assert_eq!(sim.barrier(), "footprint");
        assert!(sim.step(0.1).ok().unwrap() <= 1);
    }

    /// A scenario file's start is checked against the chosen mode's start set; a mode name
    /// that is not one is an error; a start outside the other mode's set keeps the mode.
    #[wasm_bindgen_test]
    fn scenario_starts_are_checked_against_the_barrier_mode() {
        let models = models();
        let file = |px: f64, py: f64| {
            format!(
                "{{\"scenarios\": [{{\"ego\": {{\"px\": {px}, \"py\": {py}, \"theta\": 0, \"v\": 10}},                  \"obstacle\": {{\"x\": 0, \"y\": 0, \"v\": 10}}}}]}}"
            )
        };
        let far = file(-40.0, 0.0);
        let sim = Simulation::from_scenario(&models, far.as_bytes(), None)
            .ok()
            .unwrap();
        assert_eq!(sim.barrier(), "footprint");
        let sim = Simulation::from_scenario(&models, far.as_bytes(), Some("disk".into()))
            .ok()
            .unwrap();
        assert_eq!(sim.barrier(), "disk");
        let m = message(Simulation::from_scenario(
            &models,
            far.as_bytes(),
            Some("box".into()),
        ));
        assert!(m.contains("must be"), "{m}");
        // The centre 15.6 m behind the disk's centre is outside the paper's disk (r = 15.5) but
        // its front corners are inside the footprint's (15.70 m).
        let near = file(-15.6, -12.0);
        let m = message(Simulation::from_scenario(&models, near.as_bytes(), None));
        assert!(m.contains("unsafe start"), "{m}");
        let mut sim = Simulation::from_scenario(&models, near.as_bytes(), Some("disk".into()))
            .ok()
            .unwrap();
        let m = message(sim.set_barrier("footprint"));
        assert!(m.contains("outside the footprint mode's start set"), "{m}");
        assert_eq!(sim.barrier(), "disk");
    }

    #[wasm_bindgen_test]
    fn bad_filter_input_is_a_js_error_and_the_filter_stays_usable() {
        let mut f = SafetyFilter::new(0.0, 0.0, 10.0, 2.0).ok().unwrap();
        assert!(f
            .filter(&[-30.0, f64::NAN, 0.0, 20.0], &[0.0, 0.0], 0.0, &[0.0, 0.0])
            .is_err());
        assert!(f
            .filter(&[-30.0, 0.0, 0.0], &[0.0, 0.0], 0.0, &[0.0, 0.0])
            .is_err());
        assert!(f
            .filter(
                &[-30.0, 0.0, 0.0, 20.0],
                &[0.0, 0.0],
                0.0,
                &[f64::INFINITY, 0.0]
            )
            .is_err());
        assert!(SafetyFilter::new(f64::NAN, 0.0, 10.0, 2.0).is_err());
        assert!(SafetyFilter::new(0.0, 0.0, 10.0, -1.0).is_err());
        assert!(f
            .filter(&[-30.0, 0.0, 0.0, 20.0], &[0.0, 0.0], 0.0, &[0.0, 0.0])
            .is_ok());
    }
}

/// The named QP view, as JavaScript reads it, against the flat readings of the same QP.
#[cfg(target_arch = "wasm32")]
mod qp_view {
    use super::*;
    use serde::Deserialize;

    #[derive(Deserialize, Debug)]
    #[serde(rename_all = "camelCase")]
    struct Panel {
        t: f64,
        live: bool,
        law: String,
        y: Vec<f64>,
        yhat: Vec<f64>,
        rows: Vec<Row>,
        slack: Option<f64>,
    }

    #[derive(Deserialize, Debug)]
    struct Row {
        g: Vec<f64>,
        h: f64,
        role: Role,
        active: bool,
        loosened: Option<f64>,
    }

    #[derive(Deserialize, Debug, PartialEq)]
    #[serde(tag = "kind", rename_all = "camelCase")]
    enum Role {
        Barrier { item: usize },
        Bound { control: usize, upper: bool },
        Feasibility { index: usize },
    }

    fn panel(sim: &Simulation) -> Panel {
        serde_wasm_bindgen::from_value(sim.qp_view().ok().unwrap()).unwrap()
    }

    #[wasm_bindgen_test]
    fn the_qp_view_is_the_qp_the_page_reports() {
        let models = models();
        let mut sim = Simulation::new(&models, 1.0).ok().unwrap();
        sim.set_noise(0.4).ok().unwrap();
        sim.set_speed(5.0).ok().unwrap();
        for _ in 0..12 {
            run_for(&mut sim, 0.25);
            let p = panel(&sim);
            assert!(!p.live && p.t <= sim.time() + 1e-9 && p.t > sim.time() - 0.011);
            assert_eq!((p.y.len(), p.yhat.len()), (2, 2));
            assert_eq!(p.law, sim.backup_law());
            // The footprint's four corner rows, the four bounds, then the certificate's.
            let roles: Vec<&Role> = p.rows.iter().map(|r| &r.role).collect();
            for k in 0..4 {
                assert_eq!(roles[k], &Role::Barrier { item: k });
            }
            assert_eq!(
                roles[4],
                &Role::Bound {
                    control: 0,
                    upper: true
                }
            );
            assert_eq!(
                roles[7],
                &Role::Bound {
                    control: 1,
                    upper: false
                }
            );
            assert!(roles[8..]
                .iter()
                .enumerate()
                .all(|(i, r)| **r == Role::Feasibility { index: i }));
            let count = |from: usize, to: usize| {
                p.rows[from..to].iter().filter(|r| r.active).count() as f64
            };
            let n = p.rows.len();
            assert_eq!(
                sim.active_rows(),
                vec![count(0, 4), count(4, 8), count(8, n)]
            );
            // The rows hold at ŷ, and ŷ is what the QP reading says about relaxation.
            assert_eq!(p.slack.is_some(), sim.qp()[4] == 1.0);
            for r in &p.rows {
                let lhs = r.g[0] * p.yhat[0] + r.g[1] * p.yhat[1];
                let h = r.loosened.unwrap_or(r.h);
                assert!(lhs <= h + 1e-6 * (1.0 + h.abs() + lhs.abs()), "{r:?}");
            }
        }
        // A drop onto the dCBF car: the view is the live answer, relaxed, with its loosened rows.
        let p = sim.poses();
        sim.set_obstacle(p[4] + 3.0, p[5] + 1.0).ok().unwrap();
        let view = panel(&sim);
        assert!(view.live);
        let qp = sim.qp();
        assert_eq!(view.slack.unwrap_or(0.0), qp[4 + 1]);
        if let Some(s) = view.slack {
            assert!(s > 0.0 && view.rows.iter().any(|r| r.loosened.is_some()));
        }
    }
}

/// Being the network, and the filter's knobs.
#[cfg(target_arch = "wasm32")]
mod driver_and_knobs {
    use super::*;
    use serde::Deserialize;

    #[derive(Deserialize, Debug, Clone, Copy, PartialEq)]
    #[serde(rename_all = "camelCase")]
    struct Tally {
        rounds: usize,
        samples: usize,
        unsafe_samples: usize,
        contacts: usize,
    }

    #[derive(Deserialize, Debug)]
    #[serde(rename_all = "camelCase")]
    struct Gains {
        p: [f64; 2],
        model_p: [f64; 2],
        theta_p: f64,
        theta_p_fixed: Option<f64>,
    }

    fn tallies(sim: &Simulation) -> Vec<Tally> {
        serde_wasm_bindgen::from_value(sim.tallies().ok().unwrap()).unwrap()
    }

    fn gains(sim: &Simulation) -> Gains {
        serde_wasm_bindgen::from_value(sim.gains().ok().unwrap()).unwrap()
    }

    #[wasm_bindgen_test]
    fn the_driver_steers_both_cars_and_only_the_filtered_one_stays_safe() {
        let models = models();
        let mut sim = Simulation::new(&models, 2.0).ok().unwrap();
        assert!(sim.drive(0.1, 0.0).is_err(), "the driver is off");
        sim.set_driver(true).ok().unwrap();
        assert!(sim.driver() && sim.time() == 0.0);
        let start = sim.controls();
        // Full left for half a second: both cars get the same command.
        sim.drive(0.4, 0.0).ok().unwrap();
        run_for(&mut sim, 0.5);
        let u = sim.controls();
        assert!((u[0] - (start[0] + 0.2)).abs() < 1e-6, "u̇ = y: {u:?}");
        assert!(u[2] > start[2], "the filtered car steers left too: {u:?}");
        // Then, from the start again, the vehicle stopped 30 m ahead of the unfiltered car, the
        // wheel let go and the throttle flat out for 8 s: the unfiltered car runs into the disk, the filtered one
        // never does.
        sim.restart().ok().unwrap();
        let p = sim.poses();
        let (x, y, heading) = (p[0], p[1], p[2]);
        sim.set_obstacle_speed(0.0).ok().unwrap();
        sim.set_obstacle(x + 30.0 * heading.cos(), y + 30.0 * heading.sin())
            .ok()
            .unwrap();
        sim.drive(0.0, 20.0).ok().unwrap();
        sim.set_speed(20.0).ok().unwrap();
        run_for(&mut sim, 8.0);
        let t = tallies(&sim);
        assert_eq!(t.len(), 2);
        assert!(t[0].unsafe_samples > 0, "{t:?}");
        assert_eq!(t[1].unsafe_samples, 0, "{t:?}");
        assert_eq!(t[1].contacts, 0, "{t:?}");
        assert!(sim.min_barriers()[CAR_DCBF] >= SAFE);
        // The tallies run across rounds, and start again when the driver is turned off.
        sim.reset(5.0).ok().unwrap();
        run_for(&mut sim, 1.0);
        let again = tallies(&sim);
        assert_eq!(again[0].rounds, 3);
        assert!(again[0].samples > t[0].samples && again[0].unsafe_samples >= t[0].unsafe_samples);
        sim.set_driver(false).ok().unwrap();
        assert_eq!(tallies(&sim)[0].rounds, 0);
        for bad in [f64::NAN, 11.0, -11.0] {
            sim.set_driver(true).ok().unwrap();
            assert!(sim.drive(bad, 0.0).is_err());
        }
    }

    #[wasm_bindgen_test]
    fn theta_p_is_live_and_the_gains_restart_the_round() {
        let models = models();
        let mut sim = Simulation::new(&models, 1.0).ok().unwrap();
        sim.set_speed(5.0).ok().unwrap();
        run_for(&mut sim, 0.5);
        let g = gains(&sim);
        assert_eq!(g.p, g.model_p);
        assert_eq!(g.theta_p_fixed, None);
        sim.set_theta_p(Some(7.5)).ok().unwrap();
        let t = sim.time();
        run_for(&mut sim, 0.3);
        assert!(sim.time() > t, "live: the round goes on");
        let g = gains(&sim);
        assert_eq!((g.theta_p, g.theta_p_fixed), (7.5, Some(7.5)));
        sim.set_theta_p(None).ok().unwrap();
        run_for(&mut sim, 0.3);
        assert_ne!(gains(&sim).theta_p, 7.5);
        sim.set_gains(1.5, 2.5).ok().unwrap();
        assert_eq!(sim.time(), 0.0, "the round restarted");
        assert_eq!(gains(&sim).p, [1.5, 2.5]);
        run_for(&mut sim, 1.0);
        assert!(sim.min_barriers()[CAR_DCBF] >= SAFE);
        // New rounds are drawn inside the start set of the gains in use.
        sim.reset(9.0).ok().unwrap();
        assert_eq!(gains(&sim).p, [1.5, 2.5]);
        for (a, b) in [(0.0, 2.0), (2.0, f64::NAN), (25.0, 2.0)] {
            assert!(sim.set_gains(a, b).is_err());
        }
        assert!(sim.set_theta_p(Some(0.0)).is_err());
        assert_eq!(gains(&sim).p, [1.5, 2.5]);
    }
}
