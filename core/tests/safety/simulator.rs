//! The closed-loop simulator: a seeded episode is the same natively and in wasm (golden hash),
//! a policy drives it through the held LiDAR, and bad set-ups are errors.

use dcbf_core::closed_loop::EpisodeError;
use dcbf_core::integrator::Dopri5Options;
use dcbf_core::lidar::LidarConfig;
use dcbf_core::policy::{Kind, ModelConfig, Observation, Policy};
use dcbf_core::prelude::*;
use dcbf_core::sampler::StartSampler;
use dcbf_core::scenario::Scenario;
use dcbf_core::simulator::{Controller, ReferenceSpec, SimConfig, SimError, Simulation};
use wasm_bindgen_test::wasm_bindgen_test;

fn scenario(seed: u64) -> Scenario {
    let start = StartSampler::default()
        .sample_many(&CaseStudy::default(), seed, 1)
        .remove(0);
    Scenario::new(start, seed)
}

fn config(controller: Controller, noise: f64, method: Method) -> SimConfig {
    SimConfig {
        case: CaseStudy::default(),
        lidar: LidarConfig {
            noise,
            ..LidarConfig::default()
        },
        method,
        controller,
        safety: Default::default(),
    }
}

/// FNV-1a over the bits of every recorded number.
fn hash(sim: &Simulation) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut eat = |v: f64| {
        for byte in v.to_bits().to_le_bytes() {
            h ^= u64::from(byte);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    };
    for s in sim.samples() {
        [s.t, s.b, s.slack]
            .into_iter()
            .chain(s.x)
            .chain(s.u)
            .chain(s.obstacle)
            .for_each(&mut eat);
        eat(f64::from(s.active));
    }
    for &d in sim.scan() {
        eat(d);
    }
    h
}

/// One seeded episode with LiDAR noise on, a random reference and a random-weight policy's
/// network shape in the loop is hashed; the hash is the same natively and under wasm in Node.
#[wasm_bindgen_test(unsupported = test)]
fn seeded_episode_is_bit_identical_across_targets() {
    let mut sim = Simulation::new(
        config(
            Controller::Dcbf,
            0.4,
            Method::Dopri5(Dopri5Options::default()),
        ),
        &scenario(42),
        ReferenceSpec::Random,
    )
    .unwrap();
    sim.run().unwrap();
    assert_eq!(sim.samples().len(), 1001);
    let policy = Policy::random(ModelConfig::default_shape(Kind::Dcbf), 3).unwrap();
    let mut with_policy = Simulation::new(
        config(Controller::Dcbf, 0.4, Method::SAFE_FIXED),
        &scenario(43),
        ReferenceSpec::Policy(Box::new(policy)),
    )
    .unwrap();
    for _ in 0..30 {
        with_policy.step().unwrap();
    }
    let (a, b) = (hash(&sim), hash(&with_policy));
    eprintln!("golden hashes: {a:#018x} {b:#018x}");
    assert_eq!(a, 0xa701_334b_fc8f_e3a4, "random-reference episode");
    assert_eq!(b, 0xc115_d813_75d8_b766, "policy episode");
}

#[wasm_bindgen_test(unsupported = test)]
fn the_same_seed_gives_the_same_episode_and_noise_changes_the_scan() {
    let run = |noise: f64, seed: u64| {
        let mut sim = Simulation::new(
            config(Controller::Dcbf, noise, Method::SAFE_FIXED),
            &scenario(seed),
            ReferenceSpec::Random,
        )
        .unwrap();
        for _ in 0..20 {
            sim.step().unwrap();
        }
        (hash(&sim), sim.scan().to_vec())
    };
    assert_eq!(run(0.4, 5), run(0.4, 5));
    let (clean, noisy) = (run(0.0, 5).1, run(0.4, 5).1);
    assert_ne!(clean, noisy);
    assert!(clean.iter().zip(&noisy).all(|(c, n)| n <= c && *n >= 0.0));
}

/// A random-weight policy in the loop: the dCBF keeps it safe where the plain neural ODE may not.
#[wasm_bindgen_test(unsupported = test)]
fn a_policy_drives_the_loop_and_the_filter_keeps_it_safe() {
    let mut worst = f64::INFINITY;
    for seed in 0..10 {
        let policy = Policy::random(ModelConfig::default_shape(Kind::Dcbf), seed).unwrap();
        let mut sim = Simulation::new(
            config(
                Controller::Dcbf,
                0.4,
                Method::Dopri5(Dopri5Options::default()),
            ),
            &scenario(100 + seed),
            ReferenceSpec::Policy(Box::new(policy)),
        )
        .unwrap();
        sim.run().unwrap();
        let m = sim.metrics();
        assert!(!m.collided);
        assert!(m.max_bound_violation <= 1e-9);
        worst = worst.min(m.min_b);
        // The recorded rows carry the filter's view: b's sample times are 0.01 s apart.
        let s = sim.samples();
        assert!((s[1].t - 0.01).abs() < 1e-12 && s.last().unwrap().t == 10.0);
    }
    assert!(worst >= -1e-3, "min b {worst}");
}

/// A network of the default shape reading `observation` (105 inputs for the lane one).
fn observing(observation: Observation, seed: u64) -> Policy {
    let mut c = ModelConfig::default_shape(Kind::Dcbf);
    c.observation = observation;
    c.layers[0] = 100 + observation.state_dim();
    c.input_mean = vec![0.0; c.layers[0]];
    c.input_std = vec![1.0; c.layers[0]];
    Policy::random(c, seed).unwrap()
}

#[wasm_bindgen_test(unsupported = test)]
fn a_lane_observing_policy_sees_the_lateral_offset_and_stays_safe() {
    let cfg = config(
        Controller::Dcbf,
        0.4,
        Method::Dopri5(Dopri5Options::default()),
    );
    let mut worst = f64::INFINITY;
    for seed in 0..4 {
        let policy = observing(Observation::Lane, seed);
        let mut sim = Simulation::new(
            cfg.clone(),
            &scenario(200 + seed),
            ReferenceSpec::Policy(Box::new(policy)),
        )
        .unwrap();
        sim.run().unwrap();
        worst = worst.min(sim.metrics().min_b);
    }
    assert!(worst >= -1e-3, "min b {worst}");
    // The same start moved sideways changes a lane policy's first control, since py is one of
    // its inputs; the paper's policy at the same LiDAR, δ, a, θ, v would not see it (its inputs
    // would only differ through the scan, so the test keeps the vehicle out of range).
    let first_y = |policy: &Policy, py: f64| {
        let mut s = scenario(7);
        s.start.x[1] = py;
        let mut obstacle = s.start.obstacle;
        obstacle.x0 -= 500.0;
        s.start.obstacle = obstacle;
        let mut sim = Simulation::new(
            cfg.clone(),
            &s,
            ReferenceSpec::Policy(Box::new(policy.clone())),
        )
        .unwrap();
        sim.step().unwrap();
        sim.state()[4..6].to_vec()
    };
    let lane = observing(Observation::Lane, 9);
    assert_ne!(first_y(&lane, 0.5), first_y(&lane, -0.5));
    let paper = observing(Observation::Paper, 9);
    assert_eq!(first_y(&paper, 0.5), first_y(&paper, -0.5));
    // A lane network with the paper's input count is refused by name.
    let mut c = ModelConfig::default_shape(Kind::Dcbf);
    c.observation = Observation::Lane;
    let err = Simulation::new(
        cfg.clone(),
        &scenario(1),
        ReferenceSpec::Policy(Box::new(Policy::random(c, 1).unwrap())),
    )
    .unwrap_err();
    assert!(
        matches!(err, SimError::Config(ref m) if m.contains("observation lane") && m.contains("105")),
        "{err}"
    );
}

#[wasm_bindgen_test(unsupported = test)]
fn inconsistent_set_ups_are_errors() {
    let mut small = ModelConfig::default_shape(Kind::Node);
    small.layers = vec![8, 4, 2];
    small.input_mean = vec![0.0; 8];
    small.input_std = vec![1.0; 8];
    let policy = Policy::random(small, 1).unwrap();
    let err = Simulation::new(
        config(Controller::NeuralOde, 0.0, Method::SAFE_FIXED),
        &scenario(1),
        ReferenceSpec::Policy(Box::new(policy)),
    )
    .unwrap_err();
    assert!(
        matches!(err, SimError::Config(ref m) if m.contains("8 inputs")),
        "{err}"
    );
    let err = Simulation::new(
        config(Controller::Dcbf, 1.5, Method::SAFE_FIXED),
        &scenario(1),
        ReferenceSpec::Zero,
    )
    .unwrap_err();
    assert!(matches!(err, SimError::Lidar(_)), "{err}");
    let err = Simulation::new(
        config(Controller::Dcbf, 0.0, Method::Rk4 { substeps: 0 }),
        &scenario(1),
        ReferenceSpec::Zero,
    )
    .unwrap_err();
    assert!(err.to_string().contains("substeps"), "{err}");
    let mut sim = Simulation::new(
        config(Controller::Dcbf, 0.0, Method::SAFE_FIXED),
        &scenario(1),
        ReferenceSpec::Zero,
    )
    .unwrap();
    sim.run().unwrap();
    assert!(sim.done());
    assert_eq!(
        sim.step(),
        Err(SimError::Episode(EpisodeError::Finished(100)))
    );
}

/// The simulator and the generic [`run_episode`] step the same loop: from the same scenario,
/// with the same filter, integrator and (built-in) reference, they visit the same states to the
/// last bit, and the simulator's samples give the summary's minimum and relaxation count. Both
/// barrier modes, with and without the feasibility layer, an adaptive and a fixed-step method.
#[wasm_bindgen_test(unsupported = test)]
fn the_simulator_and_run_episode_step_the_same_loop() {
    use dcbf_core::closed_loop::run_episode;
    use dcbf_core::hocbf::BarrierMode;
    use dcbf_core::safety::Safety;
    let cs = CaseStudy {
        periods: 30,
        ..CaseStudy::default()
    };
    let safeties = [
        Safety::default(),
        Safety {
            feasibility: None,
            ..Safety::default()
        },
        Safety {
            barrier: BarrierMode::Footprint,
            ..Safety::default()
        },
    ];
    let methods = [
        Method::Dopri5(Dopri5Options::default()),
        Method::Rk4 { substeps: 2 },
    ];
    let names = ["adversarial", "random", "saturate-left", "zero"];
    let mut compared = 0;
    for (k, safety) in safeties.iter().enumerate() {
        let scenarios = dcbf_core::scenario::sample_scenarios(&cs, safety, 2, 40 + k as u64);
        for (scenario, (method, name)) in scenarios.iter().cycle().zip(
            methods
                .iter()
                .flat_map(|m| names.iter().map(move |n| (m, n))),
        ) {
            let cfg = SimConfig {
                case: cs.clone(),
                lidar: LidarConfig::default(),
                method: *method,
                controller: Controller::Dcbf,
                safety: safety.clone(),
            };
            let mut sim =
                Simulation::new(cfg, scenario, ReferenceSpec::named(name).unwrap()).unwrap();
            sim.run().unwrap();

            let obstacles = scenario.obstacles();
            let mut filter = cs.safety_filter(safety, &obstacles);
            let mut reference = ReferenceSpec::named(name)
                .unwrap()
                .build(&cs, scenario)
                .unwrap();
            let disks: Vec<_> = obstacles.iter().map(|&o| cs.disk(o)).collect();
            let z0 = scenario.start.z();
            let grid = cs.grid();
            let mut integrator = safety.integrator(*method).unwrap();
            let summary = run_episode(
                &cs.bicycle(),
                Some(&mut filter),
                &mut reference,
                &disks,
                &cs.bounds(),
                &z0,
                grid,
                &mut integrator,
            )
            .unwrap();

            let what = format!("{name}, {method:?}, {:?}", safety.barrier);
            let bits = |z: &[f64]| z.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(sim.state()), bits(&summary.final_state), "{what}");
            assert_eq!(sim.stats(), summary.stats, "{what}");
            let m = sim.metrics();
            assert_eq!(m.min_b, summary.min_b, "{what}");
            assert_eq!(m.relaxed_evals, summary.relaxed_evals, "{what}");
            assert_eq!(sim.samples().len(), summary.samples, "{what}");
            compared += 1;
        }
    }
    assert_eq!(compared, safeties.len() * methods.len() * names.len());
}

/// `Stepper::hold` with the wrong number of controls is an error that changes nothing.
#[wasm_bindgen_test(unsupported = test)]
fn holding_the_wrong_number_of_controls_is_an_error() {
    use dcbf_core::closed_loop::Stepper;
    let cs = CaseStudy::default();
    let z0 = scenario(3).start.z();
    let integrator = Integrator::new(Method::Rk4 { substeps: 10 }).unwrap();
    let mut plant = Stepper::new(integrator, cs.grid(), &z0);
    let e = plant
        .hold(&cs.bicycle(), &[0.1], &mut |_, _| {})
        .unwrap_err();
    assert!(
        e.to_string().contains("1 controls for a system with 2"),
        "{e}"
    );
    assert_eq!((plant.state(), plant.period()), (&z0[..], 0));
    plant
        .hold(&cs.bicycle(), &[0.1, 0.5], &mut |_, _| {})
        .unwrap();
    assert_eq!((plant.period(), &plant.state()[4..]), (1, &[0.1, 0.5][..]));
}
