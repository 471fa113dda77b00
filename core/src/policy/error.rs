//! The error type of model loading and inference.

/// Everything that can go wrong when reading a model or evaluating it.
///
/// Loading errors name the offending JSON field or tensor; inference errors name the input.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum PolicyError {
    /// `model.json` is not valid JSON or does not match the schema (syntax error, unknown or
    /// missing field, wrong type).
    #[error("model.json: {reason}")]
    Json {
        /// The parser's message, with line and column.
        reason: String,
    },
    /// `model.json` declares a format version this build cannot read.
    #[error(
        "model.json: unsupported version {found}, this build reads version {}",
        super::VERSION
    )]
    Version {
        /// The version found in the file.
        found: u64,
    },
    /// `model.json` declares a format other than [`FORMAT`](super::FORMAT).
    #[error("model.json: format is {found:?}, expected {:?}", super::FORMAT)]
    Format {
        /// The format string found in the file.
        found: String,
    },
    /// A field of the configuration has a value outside its domain.
    #[error("model.json: field `{field}`: {reason}")]
    Config {
        /// The field, e.g. `input_std[3]` or `theta_p.min`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// `model.safetensors` cannot be parsed (empty, truncated, garbage, bad header).
    #[error("model.safetensors: {reason}")]
    Safetensors {
        /// The safetensors parser's message.
        reason: String,
    },
    /// A tensor the configuration requires is absent from `model.safetensors`.
    #[error("model.safetensors: missing tensor `{name}`")]
    MissingTensor {
        /// The tensor's key, e.g. `l2.bias`.
        name: String,
    },
    /// `model.safetensors` holds a tensor the configuration does not use.
    #[error("model.safetensors: unexpected tensor `{name}`")]
    UnexpectedTensor {
        /// The tensor's key.
        name: String,
    },
    /// A tensor has the wrong shape for the configured layer sizes.
    #[error("model.safetensors: tensor `{name}` has shape {found:?}, expected {expected:?}")]
    Shape {
        /// The tensor's key.
        name: String,
        /// The shape the configuration implies.
        expected: Vec<usize>,
        /// The shape stored in the file.
        found: Vec<usize>,
    },
    /// A tensor is not stored as f32.
    #[error("model.safetensors: tensor `{name}` has dtype {found}, expected F32")]
    Dtype {
        /// The tensor's key.
        name: String,
        /// The stored dtype, as safetensors spells it (`F64`, `BF16`, ...).
        found: String,
    },
    /// A tensor holds a NaN or infinite value.
    #[error("model.safetensors: tensor `{name}` has a non-finite value at flat index {index}")]
    NonFinite {
        /// The tensor's key.
        name: String,
        /// Row-major index of the first non-finite element.
        index: usize,
    },
    /// An input slice has the wrong length.
    #[error("input has length {found}, expected {expected}")]
    Input {
        /// The required length.
        expected: usize,
        /// The length passed.
        found: usize,
    },
    /// A prefix passed to [`Policy::set_prefix`](super::Policy::set_prefix) is longer than the input.
    #[error("prefix has length {found}, the input has only {max} entries")]
    PrefixTooLong {
        /// The network's input dimension.
        max: usize,
        /// The length passed.
        found: usize,
    },
    /// An input value is NaN or infinite.
    #[error("input value at index {index} is not finite")]
    NonFiniteInput {
        /// Index of the first non-finite value in the full (concatenated) input.
        index: usize,
    },
    /// A finite input drove the network out of the f32 range: an output is NaN or infinite.
    #[error("network output `{output}` is not finite (the input overflows f32 in the network)")]
    NonFiniteOutput {
        /// `y[0]`, `y[1]` or `theta_p`.
        output: String,
    },
    /// [`Policy::forward_with_prefix`](super::Policy::forward_with_prefix) was called without a
    /// valid prefix (never set, or the last `set_prefix` failed).
    #[error("forward_with_prefix called before a successful set_prefix")]
    PrefixNotSet,
    /// [`Policy::set_kernel`](super::Policy::set_kernel) named a kernel this CPU or build target
    /// does not run.
    #[error("the {kernel} kernel is not available on this CPU")]
    KernelUnavailable {
        /// The kernel's name.
        kernel: &'static str,
    },
}
