//! The page's scene in plain Rust (natively, and under wasm32 in Node): what the binding
//! forwards to JavaScript, without JavaScript. Bad input is a typed `SceneError` naming the argument and changes nothing; core's
//! refusals come back as `SceneError::Core` with core's reason.

use dcbf_web::{Models, Scene, SceneError, CAR_DCBF};
use wasm_bindgen_test::wasm_bindgen_test;

fn models() -> Models {
    Models::new(
        include_bytes!("../../www/models/node/model.json"),
        include_bytes!("../../www/models/node/model.safetensors"),
        include_bytes!("../../www/models/dcbf/model.json"),
        include_bytes!("../../www/models/dcbf/model.safetensors"),
    )
    .unwrap_or_else(|_| panic!("the shipped models load"))
}

fn argument<T: std::fmt::Debug>(r: Result<T, SceneError>) -> String {
    match r {
        Err(SceneError::Argument(m)) => m,
        other => panic!("expected an argument error, got {other:?}"),
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn bad_arguments_are_typed_errors_that_name_them_and_change_nothing() {
    let models = models();
    let mut scene = Scene::new(&models, 1.0).unwrap();
    scene.step(0.3).unwrap();
    let (cars, obstacle, scan) = (
        scene.read_cars(),
        scene.read_obstacle(),
        scene.scan(0.0).unwrap(),
    );
    for m in [
        argument(scene.step(f64::NAN)),
        argument(scene.step(-1.0)),
        argument(scene.set_obstacle(f64::NAN, 0.0)),
        argument(scene.set_obstacle(0.0, 2e6)),
        argument(scene.set_obstacle_speed(-3.0)),
        argument(scene.set_noise(1.5)),
        argument(scene.set_speed(0.0)),
        argument(scene.set_solver("euler")),
        argument(scene.set_barrier("circle")),
        argument(scene.reset(1.5)),
        argument(scene.scan(2.0)),
        argument(scene.history(0.0, f64::NAN)),
        argument(scene.set_gains(0.0, 2.0)),
        argument(scene.set_theta_p(Some(f64::INFINITY))),
        argument(Scene::new(&models, -1.0)),
        argument(dcbf_web::scene::time_control_periods(
            &models, "nmpc", "dopri5", 0.4, 1.0, 10.0,
        )),
    ] {
        assert!(m.contains("must be"), "{m}");
    }
    let m = argument(scene.drive(0.1, 0.0));
    assert!(m.contains("driver is off"), "{m}");
    assert_eq!(scene.read_cars(), cars);
    assert_eq!(scene.read_obstacle(), obstacle);
    assert_eq!(scene.scan(0.0).unwrap(), scan);
    assert_eq!(scene.barrier(), "footprint");
}

#[wasm_bindgen_test(unsupported = test)]
fn core_refusals_come_back_with_cores_reason() {
    let models = models();
    let near = br#"{"scenarios": [{"ego": {"px": -15.6, "py": -12, "theta": 0, "v": 10}}]}"#;
    match Scene::from_scenario_bytes(&models, near, None) {
        Err(SceneError::Core(m)) => assert!(m.contains("unsafe start"), "{m}"),
        other => panic!("{other:?}"),
    }
    let mut scene = Scene::from_scenario_bytes(&models, near, Some("disk")).unwrap();
    match scene.set_barrier("footprint") {
        Err(SceneError::Core(m)) => {
            assert!(m.contains("outside the footprint mode's start set"), "{m}")
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(scene.barrier(), "disk");
    assert!(matches!(
        Scene::from_scenario_bytes(&models, b"{\"scenarios\": []}", None),
        Err(SceneError::Core(_))
    ));
}

#[wasm_bindgen_test(unsupported = test)]
fn a_round_through_the_scene_is_the_bindings_round() {
    let models = models();
    let mut scene = Scene::new(&models, 2.0).unwrap();
    let mut sim = dcbf_web::Simulation::new(&models, 2.0).ok().unwrap();
    scene.set_noise(0.4).unwrap();
    scene.set_speed(5.0).unwrap();
    sim.set_noise(0.4).ok().unwrap();
    sim.set_speed(5.0).ok().unwrap();
    for _ in 0..8 {
        scene.step(0.25).unwrap();
        sim.step(0.25).ok().unwrap();
    }
    assert_eq!(scene.read_cars(), sim.scene().read_cars());
    assert_eq!(scene.read_qp(), sim.scene().read_qp());
    assert!(scene.read_cars()[CAR_DCBF].min_b > 0.0);
}
