//! From the dataset to batches: normalisation, loss scale, the seeded epoch plan, the dataset's checks.

use super::*;

/// The per-column mean and spread of a set of values, with a floor on the spread.
pub(super) fn mean_std(values: impl Iterator<Item = f64> + Clone, floor: f64) -> (f64, f64) {
    let (mut n, mut s) = (0usize, 0.0);
    for v in values.clone() {
        n += 1;
        s += v;
    }
    let mean = s / n.max(1) as f64;
    let var = values.map(|v| (v - mean).powi(2)).sum::<f64>() / n.max(1) as f64;
    (mean, var.sqrt().max(floor))
}

/// Normalisation of the inputs and scale of the outputs, from the training episodes.
pub fn fit_config(
    kind: Kind,
    observation: Observation,
    train: &[&dataset::EpisodeData],
    rays: usize,
    dt: f64,
) -> ModelConfig {
    let mut c = ModelConfig::default_shape(kind);
    c.observation = observation;
    let n_in = rays + observation.state_dim();
    c.layers[0] = n_in;
    let mut mean = Vec::with_capacity(n_in);
    let mut std = Vec::with_capacity(n_in);
    for r in 0..rays {
        let col = train
            .iter()
            .flat_map(move |e| e.lidar.iter().skip(r).step_by(rays).map(|&d| f64::from(d)));
        let (m, s) = mean_std(col, 1.0);
        mean.push(m as f32);
        std.push(s as f32);
    }
    // (from `u`?, column, row width, floor of the std): δ, a from `u`, then the observation's
    // columns of the state (py 0.1 m, θ 1e-2 rad, v 0.1 m/s).
    let floors = [0.1, 0.1, 1e-2, 0.1];
    let mut cols: Vec<(bool, usize, usize, f64)> = vec![(true, 0, 2, 1e-3), (true, 1, 2, 1e-2)];
    cols.extend(
        observation
            .state_columns()
            .iter()
            .map(|&j| (false, j, 4, floors[j])),
    );
    for (from_u, j, width, floor) in cols {
        let col = train.iter().flat_map(move |e| {
            let v = if from_u { &e.u } else { &e.state };
            v.iter().skip(j).step_by(width).copied()
        });
        let (m, s) = mean_std(col, floor);
        mean.push(m as f32);
        std.push(s as f32);
    }
    let scale: Vec<f32> = (0..2)
        .map(|j| {
            let col = train.iter().flat_map(move |e| {
                e.u.iter()
                    .skip(j)
                    .step_by(2)
                    .zip(e.u_next.iter().skip(j).step_by(2))
                    .map(move |(a, b)| (b - a) / dt)
            });
            let (_, s) = mean_std(col, if j == 0 { 1e-2 } else { 0.1 });
            s as f32
        })
        .collect();
    c.input_mean = mean;
    c.input_std = std;
    c.output_scale = Some(scale);
    c
}

/// The spread of the expert's controls, the loss's per-control scale.
pub fn loss_scale(train: &[&dataset::EpisodeData]) -> [f64; 2] {
    std::array::from_fn(|j| {
        let col = train
            .iter()
            .flat_map(move |e| e.u.iter().skip(j).step_by(2).copied());
        mean_std(col, if j == 0 { 1e-3 } else { 1e-2 }).1
    })
}

/// A batch of sequences `(episode, start)` with LiDAR noise levels.
pub(super) fn gather(
    episodes: &[&dataset::EpisodeData],
    picks: &[(usize, usize, f64)],
    seq: usize,
    rays: usize,
    range: f64,
    rng: &mut SimRng,
) -> candle_core::Result<SeqBatch> {
    let b = picks.len();
    let dev = Device::Cpu;
    let mut periods = Vec::with_capacity(seq);
    let mut targets = Vec::with_capacity(seq);
    let mut scan = vec![0.0; rays];
    for k in 0..seq {
        let mut lidar = Vec::with_capacity(b * rays);
        let mut x = Vec::with_capacity(b * 4);
        let mut obs = Vec::with_capacity(b * 3);
        let mut target = Vec::with_capacity(b * 2);
        for &(e, start, noise) in picks {
            let ep = episodes[e];
            let row = start + k;
            for (d, &s) in scan.iter_mut().zip(&ep.lidar[row * rays..(row + 1) * rays]) {
                *d = f64::from(s);
            }
            add_noise(&mut scan, noise, range, rng);
            lidar.extend_from_slice(&scan);
            x.extend_from_slice(&ep.state[row * 4..row * 4 + 4]);
            obs.extend_from_slice(&ep.obstacle[row * 3..row * 3 + 3]);
            target.extend_from_slice(&ep.u_next[row * 2..row * 2 + 2]);
        }
        periods.push(PeriodInput {
            lidar: Tensor::from_vec(lidar, (b, rays), &dev)?,
            x: Tensor::from_vec(x, (b, 4), &dev)?,
            obstacle: Tensor::from_vec(obs, (b, 3), &dev)?,
        });
        targets.push(Tensor::from_vec(target, (b, 2), &dev)?);
    }
    // A window from an episode's first row starts from the control the episode started with,
    // so that the expert's first step away from it (a jump of the held control) is learned too.
    let u0: Vec<f64> = picks
        .iter()
        .flat_map(|&(e, s, _)| episodes[e].control_at(s))
        .collect();
    Ok(SeqBatch {
        periods,
        u0: Tensor::from_vec(u0, (b, 2), &dev)?,
        targets,
    })
}

/// The seeded stream of an epoch (so that a resumed run sees the same batches).
pub fn epoch_rng(seed: u64, epoch: usize) -> SimRng {
    SimRng::new(seed ^ (epoch as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15))
}

/// The epoch's sequences: per episode a random offset in `[0, seq)`, then non-overlapping
/// windows, all shuffled; each with a noise level uniform in `[0, noise]`.
pub fn epoch_plan(
    lengths: &[usize],
    seq: usize,
    noise: f64,
    rng: &mut SimRng,
) -> Vec<(usize, usize, f64)> {
    let mut picks = Vec::new();
    for (e, &len) in lengths.iter().enumerate() {
        let offset = (rng.next_u64() % seq as u64) as usize;
        let mut s = offset;
        while s + seq <= len {
            picks.push((e, s, 0.0));
            s += seq;
        }
    }
    for i in (1..picks.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        picks.swap(i, j);
    }
    for p in &mut picks {
        p.2 = rng.uniform(0.0, noise);
    }
    picks
}

/// The dataset must match the case study this build trains for.
pub(super) fn check_dataset(
    data: &Dataset,
    dir: &Path,
    case: &CaseStudy,
    args: &TrainArgs,
) -> anyhow::Result<()> {
    let c = &data.manifest.config;
    let manifest = dir.join("manifest.json");
    if (c.dt - case.dt).abs() > 1e-12 {
        bail!(
            "{}: dt {} s, but the case study's control period is {} s (a dataset from another configuration)",
            manifest.display(),
            c.dt,
            case.dt
        );
    }
    let lidar = dcbf_core::lidar::LidarConfig::default();
    if c.rays != lidar.rays || (c.lidar_range - lidar.range).abs() > 1e-12 {
        bail!(
            "{}: {} rays of range {} m, but the model takes {} rays of {} m (a dataset from another configuration)",
            manifest.display(),
            c.rays,
            c.lidar_range,
            lidar.rays,
            lidar.range
        );
    }
    if c.steps < args.seq {
        bail!(
            "{}: episodes of {} periods are shorter than --seq {}",
            manifest.display(),
            c.steps,
            args.seq
        );
    }
    if c.episodes <= args.val_episodes {
        bail!(
            "{}: {} episodes leave none for training after --val-episodes {}",
            manifest.display(),
            c.episodes,
            args.val_episodes
        );
    }
    Ok(())
}

/// `picks` in `parts` contiguous chunks of near-equal size.
pub(super) fn split<T>(picks: &[T], parts: usize) -> Vec<&[T]> {
    let parts = parts.clamp(1, picks.len().max(1));
    let base = picks.len() / parts;
    let extra = picks.len() % parts;
    let mut out = Vec::with_capacity(parts);
    let mut at = 0;
    for i in 0..parts {
        let n = base + usize::from(i < extra);
        out.push(&picks[at..at + n]);
        at += n;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_window_from_the_first_row_starts_from_the_episodes_start_control() {
        let rays = 3;
        let steps = 4;
        let ep = dataset::EpisodeData {
            lidar: vec![20.0; steps * rays],
            state: (0..steps * 4).map(|i| i as f64).collect(),
            obstacle: vec![0.0; steps * 3],
            u: vec![-0.4, 4.0, -0.3, 3.0, -0.2, 2.0, -0.1, 1.0],
            u_next: vec![-0.3, 3.0, -0.2, 2.0, -0.1, 1.0, 0.0, 0.0],
            t: vec![0.0, 0.1, 0.2, 0.3],
            u_start: [0.0, -1.0],
        };
        let mut rng = SimRng::new(1);
        let picks = [(0, 0, 0.0), (0, 1, 0.0), (0, 2, 0.0)];
        let b = gather(&[&ep], &picks, 2, rays, 30.0, &mut rng).unwrap();
        let u0 = b.u0.to_vec2::<f64>().unwrap();
        // Row 0: before the expert's first control; later rows: the control held over them.
        assert_eq!(u0, vec![vec![0.0, -1.0], vec![-0.3, 3.0], vec![-0.2, 2.0]]);
        // Each period's target is the next period's control, whichever the window's start.
        let t0 = b.targets[0].to_vec2::<f64>().unwrap();
        assert_eq!(t0, vec![vec![-0.3, 3.0], vec![-0.2, 2.0], vec![-0.1, 1.0]]);
    }
}
