//! The paper's Fig. 2b: the trained models' controls in open loop against the expert's, on a
//! validation episode of the dataset. At each period `k` a model starts from the expert's state
//! and controls at `t_k`, sees the expert's (noise-free) scan, and integrates its own `u̇` over
//! the period — the closed-loop machinery of `dcbf-core` for one period, with the vehicle where
//! the data has it — and its controls at the period's end are compared with the expert's
//! (`u_next`): the imitation error without the drift of a closed loop.

use crate::dataset::EpisodeData;
use crate::plots::{save, Curve, LinePlot, Stacked};
use dcbf_core::integrator::{Dopri5Options, Method};
use dcbf_core::lidar::LidarConfig;
use dcbf_core::policy::Policy;
use dcbf_core::prelude::CaseStudy;
use dcbf_core::safety::Safety;
use dcbf_core::sampler::Start;
use dcbf_core::scenario::Scenario;
use dcbf_core::simulator::{Controller, ReferenceSpec, SimConfig, Simulation};
use serde::Serialize;
use std::path::Path;

/// One model's open-loop controls over an episode.
#[derive(Clone, Debug, Serialize)]
pub struct OpenLoopRun {
    /// `"node"` or `"dcbf"`.
    pub model: String,
    /// `[δ, a]` at the end of each period.
    pub u: Vec<[f64; 2]>,
    /// Root-mean-square error against the expert's `(δ, a)`, rad and m/s².
    pub rmse: [f64; 2],
}

/// The figure's data.
#[derive(Clone, Debug, Serialize)]
pub struct OpenLoop {
    /// The episode's index in the dataset.
    pub episode: usize,
    /// The end time of each period, s.
    pub t: Vec<f64>,
    /// The expert's `[δ, a]` there.
    pub expert: Vec<[f64; 2]>,
    /// Each model's.
    pub runs: Vec<OpenLoopRun>,
}

/// Period `k` of `episode` as a scenario of its own: the expert's state and controls at `t_k`
/// (for `k = 0` the control the episode started from, as training's windows take it), the
/// vehicle where the data has it then (constant velocity: the scene shifted to `t = 0`).
fn period_scenario(cs: &CaseStudy, episode: &EpisodeData, k: usize) -> Scenario {
    let s = &episode.state[4 * k..4 * k + 4];
    let o = &episode.obstacle[3 * k..3 * k + 3];
    let start = Start {
        x: [s[0], s[1], s[2], s[3]],
        u: episode.control_at(k),
        obstacle: cs.obstacle(o[0], o[1], o[2]),
    };
    Scenario::new(start, k as u64)
}

/// The open-loop controls of `policy` (run as `controller` with the rows of `safety`) over
/// `episode`.
pub fn run(
    episode: &EpisodeData,
    policy: &Policy,
    controller: Controller,
    safety: &Safety,
) -> anyhow::Result<Vec<[f64; 2]>> {
    let cs = CaseStudy {
        periods: 1,
        ..CaseStudy::default()
    };
    let cfg = SimConfig {
        case: cs.clone(),
        lidar: LidarConfig::default(),
        method: Method::Dopri5(Dopri5Options::default()),
        controller,
        safety: safety.clone(),
    };
    (0..episode.steps())
        .map(|k| {
            let reference = ReferenceSpec::Policy(Box::new(policy.clone()));
            let mut sim =
                Simulation::new(cfg.clone(), &period_scenario(&cs, episode, k), reference)?;
            sim.step()?;
            let z = sim.state();
            Ok([z[4], z[5]])
        })
        .collect()
}

/// Fig. 2b for `episode` (index `index`) of the node and dCBF `models` (in that order, with
/// their names), with the dCBF's rows from `safety`; writes `open_loop.{svg,png}` and
/// `open_loop.json` into `dir`.
pub fn figure(
    dir: &Path,
    index: usize,
    episode: &EpisodeData,
    models: &[(&str, &Policy)],
    safety: &Safety,
) -> anyhow::Result<OpenLoop> {
    let steps = episode.steps();
    let expert: Vec<[f64; 2]> = (0..steps)
        .map(|k| [episode.u_next[2 * k], episode.u_next[2 * k + 1]])
        .collect();
    let t: Vec<f64> = episode.t.iter().map(|t| t + 0.1).collect();
    let mut runs = Vec::new();
    for &(name, policy) in models {
        let controller = if name == "node" {
            Controller::NeuralOde
        } else {
            Controller::Dcbf
        };
        let u = run(episode, policy, controller, safety)?;
        let rmse = std::array::from_fn(|j| {
            let se: f64 = u
                .iter()
                .zip(&expert)
                .map(|(p, e)| (p[j] - e[j]).powi(2))
                .sum();
            (se / steps.max(1) as f64).sqrt()
        });
        runs.push(OpenLoopRun {
            model: name.to_string(),
            u,
            rmse,
        });
    }
    let curve = |label: &str, u: &[[f64; 2]], j: usize| Curve {
        label: label.into(),
        points: t.iter().zip(u).map(|(&t, u)| (t, u[j])).collect(),
    };
    let label = |m: &str| if m == "node" { "neural ODE" } else { "dCBF" };
    let panel = |j: usize, title: String, y: &str| LinePlot {
        title,
        x_label: "t (s)".into(),
        y_label: y.into(),
        curves: std::iter::once(curve("NMPC expert", &expert, j))
            .chain(runs.iter().map(|r| curve(label(&r.model), &r.u, j)))
            .collect(),
        log_y: false,
        hlines: Vec::new(),
        y_range: None,
    };
    save(
        &Stacked {
            panels: vec![
                panel(
                    0,
                    format!("open loop on validation episode {index}: steering angle"),
                    "δ (rad)",
                ),
                panel(1, "acceleration".into(), "a (m/s²)"),
            ],
        },
        &dir.join("open_loop"),
    )?;
    let out = OpenLoop {
        episode: index,
        t,
        expert,
        runs,
    };
    crate::files::write_atomic(
        &dir.join("open_loop.json"),
        serde_json::to_string_pretty(&out)?.as_bytes(),
    )?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The scene each period is rebuilt into is the data's: the model sees, at every period,
    /// exactly the scan the expert saw.
    #[test]
    fn each_period_sees_the_scan_of_the_data() {
        let episode = crate::generate::expert_episodes(1, 30, 4)
            .unwrap()
            .remove(0);
        let cs = CaseStudy::default();
        let cfg = SimConfig {
            case: cs.clone(),
            lidar: LidarConfig::default(),
            method: Method::Dopri5(Dopri5Options::default()),
            controller: Controller::NeuralOde,
            safety: Safety::default(),
        };
        let rays = cfg.lidar.rays;
        for k in [0, 7, 29] {
            let sim = Simulation::new(
                cfg.clone(),
                &period_scenario(&cs, &episode, k),
                ReferenceSpec::Zero,
            )
            .unwrap();
            let want = &episode.lidar[rays * k..rays * (k + 1)];
            for (a, &b) in sim.scan().iter().zip(want) {
                assert!((a - f64::from(b)).abs() < 1e-4, "period {k}: {a} vs {b}");
            }
            assert_eq!(&sim.state()[..4], &episode.state[4 * k..4 * k + 4]);
            // Period 0 from the control the episode started from, as training's windows.
            let u = if k == 0 {
                episode.u_start.to_vec()
            } else {
                episode.u[2 * k..2 * k + 2].to_vec()
            };
            assert_eq!(&sim.state()[4..6], &u[..], "period {k}");
        }
        assert_ne!(
            episode.u[..2],
            episode.u_start[..],
            "the expert's first jump"
        );
    }
}
