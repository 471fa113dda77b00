//! `model.json`: the architecture, input normalisation and dCBF parameters of a model.

use serde::{Deserialize, Serialize};

use super::error::PolicyError;
use super::mlp::OUTPUT_DIM;

/// The `format` string every `model.json` carries.
pub const FORMAT: &str = "dcbf-model";
/// The `model.json` schema version this build reads and writes.
pub const VERSION: u32 = 1;

/// Which controller the network belongs to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Kind {
    /// Differentiable-CBF policy (`"dcbf"`).
    Dcbf,
    /// Plain neural policy without a safety layer (`"node"`).
    Node,
}

/// Activation of the hidden layers; the output layer is always linear.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// `max(x, 0)` (`"relu"`).
    Relu,
    /// `tanh(x)` (`"tanh"`).
    Tanh,
}

/// How the dCBF gain ϑp is obtained.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "mode", rename_all = "lowercase", deny_unknown_fields)]
pub enum ThetaP {
    /// `{"mode": "head", "min": m}`: ϑp = m + softplus(theta_head · h_last + bias), where h_last
    /// is the activated output of the last hidden layer. Needs the `theta_head.*` tensors.
    Head {
        /// Lower bound of ϑp (finite, ≥ 0).
        min: f32,
    },
    /// `{"mode": "fixed", "value": v}`: ϑp = v (finite, > 0). No `theta_head.*` tensors allowed.
    Fixed {
        /// The constant gain.
        value: f32,
    },
}

impl Default for ThetaP {
    /// Fixed gain 2.
    fn default() -> Self {
        ThetaP::Fixed { value: 2.0 }
    }
}

/// The state inputs that follow the LiDAR block, from the ego state `x = (px, py, θ, v)` and
/// its controls `u = (δ, a)`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Observation {
    /// The paper's `(δ, a, θ, v)` (`"paper"`, the default when the field is omitted).
    #[default]
    Paper,
    /// `(δ, a, py, θ, v)` (`"lane"`): the paper's and the lateral offset from the lane's
    /// centre, as a lane-keeping camera measures it. Without it the network cannot see where
    /// the lane is once the LiDAR shows nothing but the vehicle.
    Lane,
}

impl Observation {
    /// Number of state inputs.
    pub fn state_dim(self) -> usize {
        self.state_columns().len() + 2
    }

    /// The components of `x` among the inputs, after `δ, a`: `θ, v` or `py, θ, v`.
    pub fn state_columns(self) -> &'static [usize] {
        match self {
            Self::Paper => &[2, 3],
            Self::Lane => &[1, 2, 3],
        }
    }

    /// The state inputs of `(x, u)` in the network's order, in the first
    /// [`Observation::state_dim`] entries of the array.
    pub fn inputs(self, x: &[f64], u: &[f64]) -> [f32; 5] {
        let mut out = [0.0; 5];
        out[0] = u[0] as f32;
        out[1] = u[1] as f32;
        for (o, &c) in out[2..].iter_mut().zip(self.state_columns()) {
            *o = x[c] as f32;
        }
        out
    }

    /// Its name in `model.json` and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Lane => "lane",
        }
    }

    fn is_paper(&self) -> bool {
        *self == Self::Paper
    }
}

/// Class-K gains of the HOCBF chain, `{"p": [p1, p2]}`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Gains {
    /// One gain per derivative order of the chain (each finite, > 0).
    pub p: [f64; 2],
}

impl Default for Gains {
    /// `[2, 2]`.
    fn default() -> Self {
        Gains { p: [2.0, 2.0] }
    }
}

/// The contents of `model.json`.
///
/// Unknown fields are rejected at every level except inside the free-form `training` object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Always [`FORMAT`].
    pub format: String,
    /// Always [`VERSION`].
    pub version: u32,
    /// Which controller the network belongs to.
    pub kind: Kind,
    /// Layer widths, input first, output last: `layers[i] → layers[i + 1]` is tensor `l{i}`.
    /// At least two entries, all > 0, the last equal to [`OUTPUT_DIM`].
    pub layers: Vec<usize>,
    /// Activation of the hidden layers.
    pub activation: Activation,
    /// Per-input mean; the network sees `(x − mean) / std`. Length `layers[0]`, finite.
    pub input_mean: Vec<f32>,
    /// Per-input standard deviation. Length `layers[0]`, finite, > 0.
    pub input_std: Vec<f32>,
    /// Per-output factor applied to the last layer's output; `None` (field omitted) means all 1.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub output_scale: Option<Vec<f32>>,
    /// How ϑp is obtained; omitted means fixed 2.
    #[serde(default)]
    pub theta_p: ThetaP,
    /// HOCBF class-K gains; omitted means `[2, 2]`.
    #[serde(default)]
    pub gains: Gains,
    /// The state inputs after the LiDAR block; omitted means the paper's `(δ, a, θ, v)`.
    #[serde(default, skip_serializing_if = "Observation::is_paper")]
    pub observation: Observation,
    /// The barrier mode the model was trained with: `"disk"` (omitted: the paper's) or
    /// `"footprint"`. A model may be run in the other mode (its rows are the runner's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub barrier: Option<String>,
    /// Free-form metadata recorded by the trainer (solver, seed, data hash); never checked.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub training: Option<serde_json::Value>,
}

impl ModelConfig {
    /// The barrier mode recorded in the file (the disk when omitted).
    pub fn barrier_mode(&self) -> crate::hocbf::BarrierMode {
        self.barrier
            .as_deref()
            .and_then(crate::hocbf::BarrierMode::parse)
            .unwrap_or_default()
    }
}

fn config_err(field: impl Into<String>, reason: impl Into<String>) -> PolicyError {
    PolicyError::Config {
        field: field.into(),
        reason: reason.into(),
    }
}

fn json_err(error: serde_json::Error) -> PolicyError {
    PolicyError::Json {
        reason: error.to_string(),
    }
}

/// Checks that every entry of `values` is finite (and positive when `positive`).
fn check_values(field: &str, values: &[f32], positive: bool) -> Result<(), PolicyError> {
    for (i, &v) in values.iter().enumerate() {
        if !v.is_finite() {
            return Err(config_err(
                format!("{field}[{i}]"),
                format!("{v} is not finite"),
            ));
        }
        if positive && v <= 0.0 {
            return Err(config_err(
                format!("{field}[{i}]"),
                format!("{v} is not > 0"),
            ));
        }
    }
    Ok(())
}

fn check_len(field: &str, len: usize, expected: usize, what: &str) -> Result<(), PolicyError> {
    if len == expected {
        Ok(())
    } else {
        Err(config_err(
            field,
            format!("has {len} entries, {what} is {expected}"),
        ))
    }
}

impl ModelConfig {
    /// Parses and validates the bytes of `model.json`.
    ///
    /// `format` and `version` are checked before the rest of the schema, so a file of another
    /// format or a newer version is reported as [`PolicyError::Format`] / [`PolicyError::Version`]
    /// rather than as an unknown field.
    pub fn from_json(bytes: &[u8]) -> Result<Self, PolicyError> {
        let value: serde_json::Value = serde_json::from_slice(bytes).map_err(json_err)?;
        if let Some(found) = value.get("format").and_then(serde_json::Value::as_str) {
            if found != FORMAT {
                return Err(PolicyError::Format {
                    found: found.to_owned(),
                });
            }
        }
        if let Some(found) = value.get("version").and_then(serde_json::Value::as_u64) {
            if found != u64::from(VERSION) {
                return Err(PolicyError::Version { found });
            }
        }
        let config: ModelConfig = serde_json::from_slice(bytes).map_err(json_err)?;
        config.validate()?;
        Ok(config)
    }

    /// Pretty-printed `model.json` text; [`ModelConfig::from_json`] reads it back to an equal value.
    ///
    /// Non-finite numbers (only possible in a config that fails [`ModelConfig::validate`]) are
    /// written as `null`, as serde_json does.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self)
            .expect("ModelConfig has only string map keys and infallible Serialize impls")
    }

    /// Checks every constraint of the schema that serde's types do not already express.
    pub fn validate(&self) -> Result<(), PolicyError> {
        if self.format != FORMAT {
            return Err(PolicyError::Format {
                found: self.format.clone(),
            });
        }
        if self.version != VERSION {
            return Err(PolicyError::Version {
                found: u64::from(self.version),
            });
        }
        if self.layers.len() < 2 {
            return Err(config_err(
                "layers",
                format!(
                    "has {} entries, needs at least 2 (input and output width)",
                    self.layers.len()
                ),
            ));
        }
        if let Some(i) = self.layers.iter().position(|&w| w == 0) {
            return Err(config_err(format!("layers[{i}]"), "width 0"));
        }
        let last = self.layers[self.layers.len() - 1];
        if last != OUTPUT_DIM {
            return Err(config_err(
                "layers",
                format!("output width is {last}, this build needs {OUTPUT_DIM}"),
            ));
        }
        let input_dim = self.layers[0];
        check_len("input_mean", self.input_mean.len(), input_dim, "layers[0]")?;
        check_len("input_std", self.input_std.len(), input_dim, "layers[0]")?;
        check_values("input_mean", &self.input_mean, false)?;
        check_values("input_std", &self.input_std, true)?;
        if let Some(scale) = &self.output_scale {
            check_len("output_scale", scale.len(), last, "the output width")?;
            check_values("output_scale", scale, false)?;
        }
        if let Some(b) = &self.barrier {
            if crate::hocbf::BarrierMode::parse(b).is_none() {
                return Err(config_err(
                    "barrier",
                    format!("'{b}' is not a barrier mode (disk or footprint)"),
                ));
            }
        }
        match self.theta_p {
            ThetaP::Head { min } => {
                if !(min.is_finite() && min >= 0.0) {
                    return Err(config_err(
                        "theta_p.min",
                        format!("{min} is not finite and ≥ 0"),
                    ));
                }
                if self.layers.len() < 3 {
                    return Err(config_err(
                        "theta_p",
                        "mode head needs at least one hidden layer",
                    ));
                }
            }
            ThetaP::Fixed { value } => {
                if !(value.is_finite() && value > 0.0) {
                    return Err(config_err(
                        "theta_p.value",
                        format!("{value} is not finite and > 0"),
                    ));
                }
            }
        }
        for (i, &p) in self.gains.p.iter().enumerate() {
            if !(p.is_finite() && p > 0.0) {
                return Err(config_err(
                    format!("gains.p[{i}]"),
                    format!("{p} is not finite and > 0"),
                ));
            }
        }
        Ok(())
    }

    /// The default architecture: layers (104, 128, 256, 64, 16, 2), relu, mean 0, std 1,
    /// no output scale, default gains; ϑp fixed 2 for [`Kind::Node`], a head with min 0.1 for
    /// [`Kind::Dcbf`].
    pub fn default_shape(kind: Kind) -> Self {
        let layers = vec![104, 128, 256, 64, 16, OUTPUT_DIM];
        let input_dim = layers[0];
        ModelConfig {
            format: FORMAT.to_owned(),
            version: VERSION,
            kind,
            layers,
            activation: Activation::Relu,
            input_mean: vec![0.0; input_dim],
            input_std: vec![1.0; input_dim],
            output_scale: None,
            theta_p: match kind {
                Kind::Dcbf => ThetaP::Head { min: 0.1 },
                Kind::Node => ThetaP::default(),
            },
            gains: Gains::default(),
            observation: Observation::Paper,
            barrier: None,
            training: None,
        }
    }
}
