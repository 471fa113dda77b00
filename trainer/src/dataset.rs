//! The expert dataset of `trainer generate`: one safetensors file per episode plus a JSON
//! manifest with the configuration, the seed and each file's SHA-256.
//!
//! `DIR/manifest.json`:
//! `{"format": "dcbf-dataset", "version": 1, "episodes": 201, "steps": 100, "rays": 100,
//!   "lidar_range": 30, "dt": 0.1, "seed": 0, "horizon": 20, "files": [{"name":
//!   "episodes/0000.safetensors", "sha256": "…", "min_b": …, "overtaken": true, "fallbacks": 0}]}`
//!
//! `DIR/episodes/NNNN.safetensors`, for `S` periods of `R` rays, row `k` taken at the start of
//! period `k`: `lidar` f32 `[S, R]` (noise-free; noise is training-time augmentation), `state`
//! f64 `[S, 4]` (`px, py, θ, v`), `obstacle` f64 `[S, 3]` (`x, y, v`), `u` f64 `[S, 2]` (the control
//! applied over the period), `u_next` f64 `[S, 2]` (the next period's), `t` f64 `[S]`, `u_start`
//! f64 `[2]` (the control before the first period's; absent from older files, read as `u[0]`).

use anyhow::{bail, Context};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::Path;

/// The manifest's format tag.
pub const FORMAT: &str = "dcbf-dataset";
/// The manifest's version.
pub const VERSION: u32 = 1;

/// One episode's arrays, row-major.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EpisodeData {
    /// `[steps, rays]` distances, m.
    pub lidar: Vec<f32>,
    /// `[steps, 4]`.
    pub state: Vec<f64>,
    /// `[steps, 3]`.
    pub obstacle: Vec<f64>,
    /// `[steps, 2]`.
    pub u: Vec<f64>,
    /// `[steps, 2]`.
    pub u_next: Vec<f64>,
    /// `[steps]`, s.
    pub t: Vec<f64>,
    /// The control at the episode's start, before the expert's first period sets `u[0]`
    /// (the start's `(δ, a)`: zero for the sampler's starts, the model's for DAgger's labels).
    /// Files written before it existed read as `u[0]`.
    pub u_start: [f64; 2],
}

/// The settings a dataset was generated with; a resumed run must match them exactly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetConfig {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// Number of episodes.
    pub episodes: usize,
    /// Periods per episode.
    pub steps: usize,
    /// LiDAR rays.
    pub rays: usize,
    /// LiDAR range, m.
    pub lidar_range: f64,
    /// Control period, s.
    pub dt: f64,
    /// Seed of the sampler (or null with a scenario file).
    pub seed: Option<u64>,
    /// SHA-256 of the scenario file, if one was given.
    pub scenarios_sha256: Option<String>,
    /// The NMPC's horizon.
    pub horizon: usize,
    /// `"wide"` for `generate --starts wide` (absent: the default sampler or a scenario file).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub starts: Option<String>,
}

/// One episode file in the manifest.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FileEntry {
    /// Path relative to the dataset folder.
    pub name: String,
    /// SHA-256 of its bytes, hex.
    pub sha256: String,
    /// Smallest `b` over every 0.01 s sample of the episode, m².
    pub min_b: f64,
    /// Largest distance of the controls outside their bounds.
    pub max_bound_violation: f64,
    /// Whether the overtake completed.
    pub overtaken: bool,
    /// NMPC steps that fell back to the shifted previous plan.
    pub fallbacks: usize,
    /// The start family of a wide dataset's episode (absent otherwise).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub family: Option<String>,
}

/// `manifest.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// What was generated.
    #[serde(flatten)]
    pub config: DatasetConfig,
    /// One entry per episode, in order.
    pub files: Vec<FileEntry>,
}

/// Hex SHA-256 of bytes.
pub fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// `episodes/NNNN.safetensors`.
pub fn episode_name(index: usize) -> String {
    format!("episodes/{index:04}.safetensors")
}

fn le_bytes_f64(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn le_bytes_f32(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

impl EpisodeData {
    /// Number of rows.
    pub fn steps(&self) -> usize {
        self.t.len()
    }

    /// The control a training window or an open-loop period from row `k` starts with: the
    /// episode's start control for `k = 0` (the expert's first period jumps from it to
    /// `u[0]`), else `u[k]`, the control held over period `k`.
    pub fn control_at(&self, k: usize) -> [f64; 2] {
        if k == 0 {
            self.u_start
        } else {
            [self.u[2 * k], self.u[2 * k + 1]]
        }
    }

    /// The safetensors bytes.
    pub fn to_safetensors(&self, rays: usize) -> anyhow::Result<Vec<u8>> {
        let s = self.steps();
        let blobs = [
            (
                "lidar",
                Dtype::F32,
                vec![s, rays],
                le_bytes_f32(&self.lidar),
            ),
            (
                "obstacle",
                Dtype::F64,
                vec![s, 3],
                le_bytes_f64(&self.obstacle),
            ),
            ("state", Dtype::F64, vec![s, 4], le_bytes_f64(&self.state)),
            ("t", Dtype::F64, vec![s], le_bytes_f64(&self.t)),
            ("u", Dtype::F64, vec![s, 2], le_bytes_f64(&self.u)),
            ("u_next", Dtype::F64, vec![s, 2], le_bytes_f64(&self.u_next)),
            ("u_start", Dtype::F64, vec![2], le_bytes_f64(&self.u_start)),
        ];
        let views = blobs
            .iter()
            .map(|(name, dtype, shape, bytes)| {
                Ok((*name, TensorView::new(*dtype, shape.clone(), bytes)?))
            })
            .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()?;
        Ok(safetensors::serialize(views, None)?)
    }

    /// Parses an episode file, checking every tensor's dtype and shape; `what` names the file.
    pub fn from_safetensors(
        bytes: &[u8],
        steps: usize,
        rays: usize,
        what: &str,
    ) -> anyhow::Result<Self> {
        let st = SafeTensors::deserialize(bytes)
            .with_context(|| format!("{what}: not a safetensors file"))?;
        let get = |name: &str, dtype: Dtype, shape: &[usize]| -> anyhow::Result<&[u8]> {
            let view = st
                .tensor(name)
                .with_context(|| format!("{what}: missing tensor '{name}'"))?;
            if view.dtype() != dtype {
                bail!(
                    "{what}: tensor '{name}' is {:?}, expected {dtype:?}",
                    view.dtype()
                );
            }
            if view.shape() != shape {
                bail!(
                    "{what}: tensor '{name}' has shape {:?}, expected {shape:?}",
                    view.shape()
                );
            }
            Ok(view.data())
        };
        let f64s = |name: &str, shape: &[usize]| -> anyhow::Result<Vec<f64>> {
            let v: Vec<f64> = get(name, Dtype::F64, shape)?
                .chunks_exact(8)
                .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                .collect();
            match v.iter().position(|x| !x.is_finite()) {
                Some(i) => bail!("{what}: tensor '{name}' has a non-finite value at {i}"),
                None => Ok(v),
            }
        };
        let lidar: Vec<f32> = get("lidar", Dtype::F32, &[steps, rays])?
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap_or([0; 4])))
            .collect();
        if let Some(i) = lidar.iter().position(|x| !x.is_finite()) {
            bail!("{what}: tensor 'lidar' has a non-finite value at {i}");
        }
        // `u_start` came later: a file without it holds the six others only.
        let has_start = st.names().contains(&"u_start");
        let (names, expected) = (st.names().len(), 6 + usize::from(has_start));
        if names != expected {
            bail!("{what}: holds {names} tensors, expected {expected}");
        }
        let u = f64s("u", &[steps, 2])?;
        let u_start = if has_start {
            let v = f64s("u_start", &[2])?;
            [v[0], v[1]]
        } else {
            // (An episode of no periods has no first row: it started from rest.)
            [0, 1].map(|j| u.get(j).copied().unwrap_or(0.0))
        };
        Ok(Self {
            lidar,
            state: f64s("state", &[steps, 4])?,
            obstacle: f64s("obstacle", &[steps, 3])?,
            u,
            u_next: f64s("u_next", &[steps, 2])?,
            t: f64s("t", &[steps])?,
            u_start,
        })
    }
}

/// A loaded, checked dataset.
#[derive(Clone, Debug)]
pub struct Dataset {
    /// Its manifest.
    pub manifest: Manifest,
    /// The episodes, in order.
    pub episodes: Vec<EpisodeData>,
}

/// Reads and checks `DIR/manifest.json` (format, version) and every episode file it lists
/// (present, SHA-256, dtypes and shapes).
pub fn load(dir: &Path) -> anyhow::Result<Dataset> {
    let path = dir.join("manifest.json");
    let text = std::fs::read(&path).with_context(|| format!("reading {}", path.display()))?;
    let manifest: Manifest = serde_json::from_slice(&text)
        .with_context(|| format!("{}: not a dataset manifest", path.display()))?;
    let c = &manifest.config;
    if c.format != FORMAT {
        bail!(
            "{}: format '{}', expected '{FORMAT}'",
            path.display(),
            c.format
        );
    }
    if c.version != VERSION {
        bail!(
            "{}: version {}, this build reads version {VERSION}",
            path.display(),
            c.version
        );
    }
    if manifest.files.len() != c.episodes {
        bail!(
            "{}: lists {} files for {} episodes",
            path.display(),
            manifest.files.len(),
            c.episodes
        );
    }
    let episodes = manifest
        .files
        .iter()
        .map(|f| {
            let p = dir.join(&f.name);
            let bytes = std::fs::read(&p).with_context(|| format!("reading {}", p.display()))?;
            if sha256_hex(&bytes) != f.sha256 {
                bail!(
                    "{}: contents do not match the manifest's SHA-256 (truncated or changed)",
                    p.display()
                );
            }
            EpisodeData::from_safetensors(&bytes, c.steps, c.rays, &p.display().to_string())
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    Ok(Dataset { manifest, episodes })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn episode() -> EpisodeData {
        EpisodeData {
            lidar: vec![30.0, 12.5, 29.0, 11.0, 28.0, 9.5],
            state: (0..12).map(|i| i as f64 * 0.5).collect(),
            obstacle: (0..9).map(|i| i as f64).collect(),
            u: vec![-0.3, 4.0, -0.2, 3.5, -0.1, 3.0],
            u_next: vec![-0.2, 3.5, -0.1, 3.0, 0.0, 2.0],
            t: vec![0.0, 0.1, 0.2],
            u_start: [0.05, -1.0],
        }
    }

    #[test]
    fn the_start_control_round_trips_and_older_files_read_as_the_first_row() {
        let e = episode();
        let bytes = e.to_safetensors(2).unwrap();
        assert_eq!(EpisodeData::from_safetensors(&bytes, 3, 2, "f").unwrap(), e);
        // A file of the six tensors before `u_start`: the episode starts from `u[0]`, as
        // training read every file then.
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let old: Vec<(String, TensorView)> = st
            .tensors()
            .into_iter()
            .filter(|(n, _)| n != "u_start")
            .collect();
        let old = safetensors::serialize(old, None).unwrap();
        let read = EpisodeData::from_safetensors(&old, 3, 2, "f").unwrap();
        assert_eq!(read.u_start, [-0.3, 4.0]);
        assert_eq!(read.u, e.u);
        // A malformed start control is named.
        let bad = EpisodeData {
            u_start: [f64::NAN, 0.0],
            ..e
        };
        let err = EpisodeData::from_safetensors(&bad.to_safetensors(2).unwrap(), 3, 2, "f")
            .unwrap_err()
            .to_string();
        assert!(err.contains("'u_start' has a non-finite value"), "{err}");
    }
}
