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

/// Each car's smallest recorded `b` of the round.
fn min_b(sim: &Simulation) -> Vec<f64> {
    sim.scene().read_cars().iter().map(|c| c.min_b).collect()
}

fn run_for(sim: &mut Simulation, seconds: f64) {
    let end = sim.time() + seconds;
    while sim.time() < end - 1e-9 {
        assert!(sim.step(0.25).ok().unwrap() > 0);
    }
}

/// With the driver on: the vehicle stopped 30 m ahead of the unfiltered car, the wheel let go
/// and the throttle flat out for 8 s.
fn drive_into_a_stopped_vehicle(sim: &mut Simulation) {
    let p = sim.scene().read_cars()[CAR_NODE].pose;
    sim.set_obstacle_speed(0.0).ok().unwrap();
    sim.set_obstacle(p.px + 30.0 * p.theta.cos(), p.py + 30.0 * p.theta.sin())
        .ok()
        .unwrap();
    sim.drive(0.0, 20.0).ok().unwrap();
    sim.set_speed(20.0).ok().unwrap();
    run_for(sim, 8.0);
}

#[wasm_bindgen_test(unsupported = test)]
fn filters_and_reports_the_chain() {
    let mut f = SafetyFilter::new(0.0, 0.0, 10.0, 2.0).ok().unwrap();
    let out = f
        .filter_rates(&[-30.0, 0.0, 0.0, 20.0], &[0.0, 0.0], 0.0, &[0.0, 4.0])
        .ok()
        .unwrap();
    assert!(out.yhat.iter().all(|v| v.is_finite()));
    assert!(!out.relaxed && out.slack == 0.0);
    // The bound row ȧ ≤ k (a_max − a) = 4 holds.
    assert!(out.yhat[1] <= 4.0 + 1e-9);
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
        let cars = sim.scene().read_cars();
        let min_b = min_b(&sim);
        assert!(min_b[CAR_DCBF] >= SAFE, "{solver}: dCBF min b {}", min_b[1]);
        assert!(min_b[CAR_NODE] < min_b[CAR_DCBF], "{solver}: {min_b:?}");
        assert!(min_b[CAR_NODE] < 0.0, "{solver}: {min_b:?}");
        // Every reading names what it is and holds finite values.
        assert_eq!(cars.len(), 2);
        assert_eq!((cars[0].controller, cars[1].controller), ("node", "dcbf"));
        for c in &cars {
            let p = c.pose;
            let numbers = [
                p.px,
                p.py,
                p.theta,
                p.v,
                c.controls.delta,
                c.controls.a,
                c.b,
                c.min_b_items,
            ];
            assert!(numbers.iter().all(|x| x.is_finite()), "{c:?}");
            assert!(c.qp.slack.is_finite() && c.qp.max_slack.is_finite() && c.error.is_none());
        }
        for (v, len) in [
            (sim.scan(1.0).ok().unwrap(), 100),
            (sim.ray_ends(0.0).ok().unwrap(), 200),
        ] {
            assert_eq!(v.len(), len);
            assert!(v.iter().all(|x| x.is_finite()), "{v:?}");
        }
        let (o, d, rows) = (
            sim.scene().read_obstacle(),
            sim.scene().read_disk(),
            sim.scene().read_rows(),
        );
        assert!(
            [o.cx, o.cy, o.length, o.width, o.speed, d.cx, d.cy, d.radius]
                .iter()
                .all(|x| x.is_finite())
        );
        assert_eq!((rows.mode, rows.items.len()), ("footprint", 4));
        let u = cars[CAR_DCBF].controls;
        let bounds = sim.scene().read_bounds();
        assert!(u.delta.abs() <= bounds.delta_max + 1e-9 && u.a.abs() <= bounds.accel_max + 1e-9);
        let history = sim.history(1.0, 2.0).ok().unwrap();
        assert_eq!(
            history.len(),
            201 * 5,
            "2 s of 0.01 s samples, 5 numbers each"
        );
        assert_eq!(sim.step_times(1.0).ok().unwrap().len(), 100);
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
    let disk = sim.scene().read_disk();
    let rows = sim.scene().read_rows();
    let item_disk = rows.item_disk;
    assert_eq!(
        (item_disk.cx, item_disk.cy),
        (disk.cx, disk.cy),
        "the same centre"
    );
    assert!((item_disk.radius - (15.5f64 * 15.5 + 2.5 * 2.5).sqrt()).abs() < 1e-12);
    assert!((disk.radius - 15.5).abs() < 1e-12);
    // The four items are the rectangle's corners: front-left, front-right, rear-left, rear-right.
    let (items, pose) = (&rows.items, sim.scene().read_cars()[CAR_DCBF].pose);
    let names: Vec<&str> = items.iter().map(|i| i.name).collect();
    assert_eq!(
        names,
        ["front-left", "front-right", "rear-left", "rear-right"]
    );
    let corner = |k: usize| [items[k].x, items[k].y];
    let dist = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]);
    assert!((dist(corner(0), corner(1)) - 2.0).abs() < 1e-9, "width");
    assert!((dist(corner(0), corner(2)) - 5.0).abs() < 1e-9, "length");
    let centre = [
        (corner(0)[0] + corner(3)[0]) / 2.0,
        (corner(0)[1] + corner(3)[1]) / 2.0,
    ];
    assert!(dist(centre, [pose.px, pose.py]) < 1e-9);
    let ahead =
        pose.theta.cos() * (corner(0)[0] - pose.px) + pose.theta.sin() * (corner(0)[1] - pose.py);
    assert!((ahead - 2.5).abs() < 1e-9, "front-left first: {ahead}");
    for (k, item) in items.iter().enumerate() {
        // b_q = |corner − centre|² − R'².
        let d = dist(corner(k), [item_disk.cx, item_disk.cy]);
        assert!((item.b - (d * d - item_disk.radius * item_disk.radius)).abs() < 1e-6);
    }
    let active_items = items.iter().filter(|i| i.active).count();
    assert_eq!(rows.active.barrier, active_items);
    let f = &rows.feasibility;
    assert!(
        f.law_index.is_some() && f.score.is_some_and(|s| s >= 0.0) && f.uncertified_periods == 0,
        "certified: {f:?}"
    );
    assert!(!f.law.is_empty());

    let start = |sim: &Simulation| {
        let poses: Vec<_> = sim.scene().read_cars().iter().map(|c| c.pose).collect();
        (poses, sim.scene().read_obstacle())
    };
    sim.set_barrier("disk").ok().unwrap();
    assert_eq!((sim.barrier(), sim.time()), ("disk".to_string(), 0.0));
    let disk_start = start(&sim);
    let rows = sim.scene().read_rows();
    assert_eq!(
        (rows.mode, rows.items.len()),
        ("disk", 1),
        "one item: the centre"
    );
    let (item, car) = (rows.items[0], sim.scene().read_cars()[CAR_DCBF].clone());
    assert_eq!(
        (item.name, item.x, item.y),
        ("centre", car.pose.px, car.pose.py)
    );
    let d = sim.scene().read_disk();
    assert_eq!(
        (rows.item_disk.cx, rows.item_disk.cy, rows.item_disk.radius),
        (d.cx, d.cy, d.radius)
    );
    assert_eq!(item.b, car.b);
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
/// disk and its QP is never relaxed; a driven round into a stopped vehicle, where the
/// unfiltered car touches it, shows the check sees contacts.
#[wasm_bindgen_test(unsupported = test)]
fn in_footprint_mode_the_dcbf_car_never_touches_the_vehicle() {
    let models = models();
    for seed in [1.0, 2.0, 5.0] {
        let mut sim = Simulation::new(&models, seed).ok().unwrap();
        sim.set_noise(0.4).ok().unwrap();
        sim.set_speed(20.0).ok().unwrap();
        let mut corner_active = 0;
        while sim.time() < 10.0 - 1e-9 {
            sim.step(0.05).ok().unwrap();
            corner_active += usize::from(sim.scene().read_rows().active.barrier > 0);
        }
        let (cars, rows) = (sim.scene().read_cars(), sim.scene().read_rows());
        let (node, dcbf) = (&cars[CAR_NODE], &cars[CAR_DCBF]);
        eprintln!(
            "seed {seed}, footprint: {cars:?}, feasibility {:?}, frames with an active corner row {corner_active}",
            rows.feasibility
        );
        assert_eq!(dcbf.contacts.samples, 0, "seed {seed}: dCBF contacts");
        assert!(dcbf.min_b_items >= SAFE, "seed {seed}: {dcbf:?}");
        assert!(dcbf.min_b >= SAFE);
        assert_eq!(dcbf.qp.relaxed_samples, 0, "seed {seed}: relaxed samples");
        assert_eq!(
            rows.feasibility.uncertified_periods, 0,
            "seed {seed}: uncertified periods"
        );
        eprintln!(
            "seed {seed}: the neural ODE's contact samples {}",
            node.contacts.samples
        );
    }
    // The vehicle stopped 30 m ahead, the throttle flat out for 8 s: the unfiltered car runs
    // into it, the filtered one never touches it.
    let mut sim = Simulation::new(&models, 2.0).ok().unwrap();
    sim.set_driver(true).ok().unwrap();
    drive_into_a_stopped_vehicle(&mut sim);
    let cars = sim.scene().read_cars();
    assert!(cars[CAR_NODE].contacts.samples > 0, "{cars:?}");
    assert_eq!(cars[CAR_DCBF].contacts.samples, 0, "{cars:?}");
}

#[wasm_bindgen_test(unsupported = test)]
fn the_same_seed_gives_the_same_round_and_noise_changes_the_lidar() {
    let models = models();
    let round = |noise: f64| {
        let mut sim = Simulation::new(&models, 5.0).ok().unwrap();
        sim.set_noise(noise).ok().unwrap();
        sim.set_speed(5.0).ok().unwrap();
        run_for(&mut sim, 3.0);
        let poses: Vec<_> = sim.scene().read_cars().iter().map(|c| c.pose).collect();
        (poses, sim.scan(0.0).ok().unwrap())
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
    let p = sim.scene().read_cars()[CAR_DCBF].pose;
    sim.set_obstacle(p.px + 8.0, p.py).ok().unwrap();
    let o = sim.scene().read_obstacle();
    assert!((o.cx - p.px - 8.0).abs() < 1e-9 && (o.cy - p.py).abs() < 1e-9);
    let dcbf = sim.scene().read_cars()[CAR_DCBF].clone();
    assert!(dcbf.b < 0.0, "the dCBF car is inside the disk: {dcbf:?}");
    let scan = sim.scan(1.0).ok().unwrap();
    assert!(
        scan.iter().any(|&d| d < 8.0),
        "the LiDAR sees the drop at once"
    );
    // The dCBF's answer to the new scene, before the next period: its status is shown at once.
    eprintln!("qp after the drop: {:?}", dcbf.qp);
    // The front corners are inside their disk, and the item readings follow the drop at once.
    let items = sim.scene().read_rows().items;
    assert!(items[0].b < 0.0 && items[1].b < 0.0, "{items:?}");
    assert!(!dcbf.contacts.touching, "8 m ahead is not a contact yet");
    run_for(&mut sim, 2.0);
    let dcbf = sim.scene().read_cars()[CAR_DCBF].clone();
    assert!(dcbf.min_b < 0.0);
    assert!(dcbf.pose.px.is_finite() && dcbf.pose.py.is_finite());
    assert!(dcbf.error.is_none());
    eprintln!("2 s after the drop: {dcbf:?}");
    assert!(dcbf.qp.slack.is_finite() && dcbf.qp.slack >= 0.0);
    sim.set_obstacle_speed(0.0).ok().unwrap();
    run_for(&mut sim, 1.0);
    sim.reset(4.0).ok().unwrap();
    assert_eq!((sim.time(), sim.seed()), (0.0, 4.0));
    assert!(min_b(&sim).iter().all(|&b| b > 0.0));
}

#[wasm_bindgen_test(unsupported = test)]
fn the_ghost_runs_the_nmpc_expert_and_the_benchmark_times_periods() {
    let models = models();
    let mut sim = Simulation::new(&models, 6.0).ok().unwrap();
    sim.set_ghost(true).ok().unwrap();
    assert_eq!(sim.car_count(), 3);
    sim.set_speed(5.0).ok().unwrap();
    run_for(&mut sim, 1.0);
    let ghost = sim.scene().read_cars()[2].clone();
    assert!(ghost.controller == "nmpc" && ghost.min_b > 0.0, "{ghost:?}");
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
            JsValue::from_str("{\"scenarios\": []}"),
            None,
        ));
        assert!(m.contains("no scenario"), "{m}");
    }

    #[wasm_bindgen_test]
    fn non_finite_and_out_of_range_arguments_are_js_errors_and_change_nothing() {
        let models = models();
        let mut sim = Simulation::new(&models, 1.0).ok().unwrap();
        sim.step(0.3).ok().unwrap();
        let (cars, obstacle, scan) = (
            sim.scene().read_cars(),
            sim.scene().read_obstacle(),
            sim.scan(0.0).ok().unwrap(),
        );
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
            message(sim.set_gains(0.0, 2.0)),
            message(sim.set_gains(2.0, 21.0)),
            message(sim.set_theta_p(Some(f64::NAN))),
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
        let m = message(sim.drive(0.1, 0.0));
        assert!(m.contains("driver is off"), "{m}");
        assert_eq!(sim.scene().read_cars(), cars);
        assert_eq!(sim.scene().read_obstacle(), obstacle);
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
        // The file as bytes, as text or as an object of its shape: the same round.
        let bytes = |text: &str| JsValue::from(js_sys::Uint8Array::from(text.as_bytes()));
        let object = |text: &str| {
            use serde::Serialize;
            let value: serde_json::Value = serde_json::from_str(text).unwrap();
            value
                .serialize(&serde_wasm_bindgen::Serializer::json_compatible())
                .unwrap()
        };
        let poses = |sim: &Simulation| -> Vec<_> {
            sim.scene().read_cars().iter().map(|c| c.pose).collect()
        };
        let from_bytes = Simulation::from_scenario(&models, bytes(&far), None)
            .ok()
            .unwrap();
        for value in [JsValue::from_str(&far), object(&far)] {
            let sim = Simulation::from_scenario(&models, value, None)
                .ok()
                .unwrap();
            assert_eq!(poses(&sim), poses(&from_bytes));
            assert_eq!(
                sim.scene().read_obstacle(),
                from_bytes.scene().read_obstacle()
            );
        }
        let m = message(Simulation::from_scenario(
            &models,
            JsValue::from_f64(3.0),
            None,
        ));
        assert!(m.contains("expected the file's bytes"), "{m}");
        let m = message(Simulation::from_scenario(
            &models,
            object("{\"scenarios\": 3}"),
            None,
        ));
        assert!(m.contains("scenario"), "{m}");
        let sim = Simulation::from_scenario(&models, bytes(&far), None)
            .ok()
            .unwrap();
        assert_eq!(sim.barrier(), "footprint");
        let sim = Simulation::from_scenario(&models, bytes(&far), Some("disk".into()))
            .ok()
            .unwrap();
        assert_eq!(sim.barrier(), "disk");
        let m = message(Simulation::from_scenario(
            &models,
            bytes(&far),
            Some("box".into()),
        ));
        assert!(m.contains("must be"), "{m}");
        // The centre 15.6 m behind the disk's centre is outside the paper's disk (r = 15.5) but
        // its front corners are inside the footprint's (15.70 m).
        let near = file(-15.6, -12.0);
        let m = message(Simulation::from_scenario(
            &models,
            JsValue::from_str(&near),
            None,
        ));
        assert!(m.contains("unsafe start"), "{m}");
        let mut sim =
            Simulation::from_scenario(&models, JsValue::from_str(&near), Some("disk".into()))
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

/// The named QP view, as JavaScript reads it, against the other readings of the same QP.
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
            assert_eq!(p.law, sim.scene().read_rows().feasibility.law);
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
            let count =
                |from: usize, to: usize| p.rows[from..to].iter().filter(|r| r.active).count();
            let n = p.rows.len();
            let active = sim.scene().read_rows().active;
            assert_eq!(
                [active.barrier, active.bound, active.feasibility],
                [count(0, 4), count(4, 8), count(8, n)]
            );
            // The rows hold at ŷ, and ŷ is what the QP reading says about relaxation.
            assert_eq!(
                p.slack.is_some(),
                sim.scene().read_cars()[CAR_DCBF].qp.relaxed
            );
            for r in &p.rows {
                let lhs = r.g[0] * p.yhat[0] + r.g[1] * p.yhat[1];
                let h = r.loosened.unwrap_or(r.h);
                assert!(lhs <= h + 1e-6 * (1.0 + h.abs() + lhs.abs()), "{r:?}");
            }
        }
        // A drop onto the dCBF car: the view is the live answer, relaxed, with its loosened rows.
        let p = sim.scene().read_cars()[CAR_DCBF].pose;
        sim.set_obstacle(p.px + 3.0, p.py + 1.0).ok().unwrap();
        let view = panel(&sim);
        assert!(view.live);
        assert_eq!(
            view.slack.unwrap_or(0.0),
            sim.scene().read_cars()[CAR_DCBF].qp.slack
        );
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
        let delta = |sim: &Simulation| -> Vec<f64> {
            sim.scene()
                .read_cars()
                .iter()
                .map(|c| c.controls.delta)
                .collect()
        };
        let start = delta(&sim);
        // Full left for half a second: both cars get the same command.
        sim.drive(0.4, 0.0).ok().unwrap();
        run_for(&mut sim, 0.5);
        let u = delta(&sim);
        assert!((u[0] - (start[0] + 0.2)).abs() < 1e-6, "u̇ = y: {u:?}");
        assert!(u[1] > start[1], "the filtered car steers left too: {u:?}");
        // Then, from the start again, the vehicle stopped 30 m ahead of the unfiltered car, the
        // wheel let go and the throttle flat out for 8 s: the unfiltered car runs into the disk, the filtered one
        // never does.
        sim.restart().ok().unwrap();
        drive_into_a_stopped_vehicle(&mut sim);
        let t = tallies(&sim);
        assert_eq!(t.len(), 2);
        assert!(t[0].unsafe_samples > 0, "{t:?}");
        assert_eq!(t[1].unsafe_samples, 0, "{t:?}");
        assert_eq!(t[1].contacts, 0, "{t:?}");
        assert!(min_b(&sim)[CAR_DCBF] >= SAFE);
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
        assert!(min_b(&sim)[CAR_DCBF] >= SAFE);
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
