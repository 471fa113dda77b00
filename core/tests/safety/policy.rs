//! Tests of the policy module: round trips, an independent f64 reference, the prefix fast
//! path, malformed files and inputs, and the no-allocation property.

// The f64 reference is written as naive index loops on purpose.
#![allow(clippy::needless_range_loop)]

use dcbf_core::policy::*;
use wasm_bindgen_test::wasm_bindgen_test;

// ---------------------------------------------------------------- helpers

/// xorshift64*, independent of the library's splitmix64.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }
    /// Uniform on [lo, hi).
    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * ((self.next() >> 40) as f32 / (1u64 << 24) as f32)
    }
    fn vec(&mut self, n: usize, lo: f32, hi: f32) -> Vec<f32> {
        (0..n).map(|_| self.range(lo, hi)).collect()
    }
}

/// A tensor for the hand-written safetensors writer: name, dtype string, shape, raw bytes.
type RawTensor = (String, &'static str, Vec<usize>, Vec<u8>);

fn le32(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn le64(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|&x| f64::from(x).to_le_bytes()).collect()
}

/// A minimal safetensors writer following the spec (u64 LE header length, JSON header,
/// concatenated data), independent of the library's use of the safetensors crate.
fn write_safetensors(tensors: &[RawTensor]) -> Vec<u8> {
    let mut header = String::from("{");
    let mut offset = 0;
    for (i, (name, dtype, shape, bytes)) in tensors.iter().enumerate() {
        if i > 0 {
            header.push(',');
        }
        let shape: Vec<String> = shape.iter().map(|s| s.to_string()).collect();
        header.push_str(&format!(
            "\"{name}\":{{\"dtype\":\"{dtype}\",\"shape\":[{}],\"data_offsets\":[{offset},{}]}}",
            shape.join(","),
            offset + bytes.len()
        ));
        offset += bytes.len();
    }
    header.push('}');
    while header.len() % 8 != 0 {
        header.push(' ');
    }
    let mut out = (header.len() as u64).to_le_bytes().to_vec();
    out.extend_from_slice(header.as_bytes());
    for (_, _, _, bytes) in tensors {
        out.extend_from_slice(bytes);
    }
    out
}

/// A network built in the test, with its weights in candle's (out, in) layout.
struct RefNet {
    config: ModelConfig,
    weights: Vec<Vec<f32>>,
    biases: Vec<Vec<f32>>,
    head: Option<(Vec<f32>, f32)>,
}

impl RefNet {
    /// Random weights, non-trivial normalisation and output scale.
    fn new(layers: &[usize], activation: Activation, theta_p: ThetaP, seed: u64) -> Self {
        let mut rng = Rng(seed);
        let mut config = ModelConfig::default_shape(Kind::Dcbf);
        config.layers = layers.to_vec();
        config.activation = activation;
        config.theta_p = theta_p;
        config.input_mean = rng.vec(layers[0], -2.0, 2.0);
        config.input_std = rng.vec(layers[0], 0.5, 3.0);
        config.output_scale = Some(vec![3.0, -0.5]);
        let mut weights = Vec::new();
        let mut biases = Vec::new();
        for pair in layers.windows(2) {
            let bound = 1.0 / (pair[0] as f32).sqrt();
            weights.push(rng.vec(pair[1] * pair[0], -bound, bound));
            biases.push(rng.vec(pair[1], -bound, bound));
        }
        let head = match theta_p {
            ThetaP::Head { .. } => {
                let h = layers[layers.len() - 2];
                Some((rng.vec(h, -1.0, 1.0), rng.range(-0.5, 0.5)))
            }
            ThetaP::Fixed { .. } => None,
        };
        RefNet {
            config,
            weights,
            biases,
            head,
        }
    }

    fn tensors(&self) -> Vec<RawTensor> {
        let l = &self.config.layers;
        let mut t = Vec::new();
        for i in 0..l.len() - 1 {
            t.push((
                format!("l{i}.weight"),
                "F32",
                vec![l[i + 1], l[i]],
                le32(&self.weights[i]),
            ));
            t.push((
                format!("l{i}.bias"),
                "F32",
                vec![l[i + 1]],
                le32(&self.biases[i]),
            ));
        }
        if let Some((w, b)) = &self.head {
            t.push(("theta_head.weight".into(), "F32", vec![1, w.len()], le32(w)));
            t.push(("theta_head.bias".into(), "F32", vec![1], le32(&[*b])));
        }
        t
    }

    fn json(&self) -> Vec<u8> {
        self.config.to_json().into_bytes()
    }

    fn policy(&self) -> Policy {
        Policy::from_bytes(&self.json(), &write_safetensors(&self.tensors())).unwrap()
    }

    /// Naive f64 forward pass: (y, head pre-activation z if any).
    fn forward64(&self, x: &[f32]) -> ([f64; 2], Option<f64>) {
        let c = &self.config;
        let mut h: Vec<f64> = x
            .iter()
            .zip(&c.input_mean)
            .zip(&c.input_std)
            .map(|((&x, &m), &s)| (f64::from(x) - f64::from(m)) / f64::from(s))
            .collect();
        let n = c.layers.len() - 1;
        let mut z = None;
        for l in 0..n {
            let (n_in, n_out) = (c.layers[l], c.layers[l + 1]);
            let mut next = vec![0.0f64; n_out];
            for o in 0..n_out {
                let mut s = 0.0;
                for i in 0..n_in {
                    s += f64::from(self.weights[l][o * n_in + i]) * h[i];
                }
                s += f64::from(self.biases[l][o]);
                next[o] = if l + 1 < n {
                    match c.activation {
                        Activation::Relu => s.max(0.0),
                        Activation::Tanh => s.tanh(),
                    }
                } else {
                    s
                };
            }
            if l + 2 == n {
                if let Some((w, b)) = &self.head {
                    let dot: f64 = w.iter().zip(&next).map(|(&w, &h)| f64::from(w) * h).sum();
                    z = Some(dot + f64::from(*b));
                }
            }
            h = next;
        }
        let scale = c.output_scale.clone().unwrap_or(vec![1.0; 2]);
        ([h[0] * f64::from(scale[0]), h[1] * f64::from(scale[1])], z)
    }
}

impl RefNet {
    /// Naive f32 forward pass in the order the policy documents: each pre-activation
    /// `(Σ_i W[o][i]·x_norm[i]) + b[o]`, the sum from 0 taken one term at a time in increasing
    /// `i`. Returns `y` (scaled) only: the bit pattern any kernel must reproduce.
    fn forward32(&self, x: &[f32]) -> [f32; 2] {
        let c = &self.config;
        let mut h: Vec<f32> = x
            .iter()
            .zip(&c.input_mean)
            .zip(&c.input_std)
            .map(|((&x, &m), &s)| (x - m) / s)
            .collect();
        let n = c.layers.len() - 1;
        for l in 0..n {
            let (n_in, n_out) = (c.layers[l], c.layers[l + 1]);
            let mut next = vec![0.0f32; n_out];
            for o in 0..n_out {
                let mut s = 0.0f32;
                for i in 0..n_in {
                    s += self.weights[l][o * n_in + i] * h[i];
                }
                s += self.biases[l][o];
                next[o] = if l + 1 < n {
                    match c.activation {
                        Activation::Relu => s.max(0.0),
                        Activation::Tanh => libm::tanhf(s),
                    }
                } else {
                    s
                };
            }
            h = next;
        }
        let scale = c.output_scale.clone().unwrap_or(vec![1.0; 2]);
        [h[0] * scale[0], h[1] * scale[1]]
    }
}

fn softplus64(z: f64) -> f64 {
    z.max(0.0) + (-z.abs()).exp().ln_1p()
}

/// |a − b| ≤ 1e-5 · max(1, |b|).
fn assert_close(a: f32, b: f64, what: &str) {
    let tol = 1e-5 * b.abs().max(1.0);
    assert!(
        (f64::from(a) - b).abs() <= tol,
        "{what}: {a} vs reference {b} (tolerance {tol})"
    );
}

/// A raw input around the configured mean.
fn raw_input(rng: &mut Rng, config: &ModelConfig) -> Vec<f32> {
    config
        .input_mean
        .iter()
        .zip(&config.input_std)
        .map(|(&m, &s)| m + s * rng.range(-2.0, 2.0))
        .collect()
}

fn small_net() -> RefNet {
    RefNet::new(&[4, 3, 2], Activation::Relu, ThetaP::Head { min: 0.1 }, 11)
}

fn load_err(json: &[u8], st: &[u8]) -> PolicyError {
    Policy::from_bytes(json, st).expect_err("the model should be rejected")
}

fn json_with(edit: impl FnOnce(&mut serde_json::Value)) -> Vec<u8> {
    let mut v: serde_json::Value = serde_json::from_str(&small_net().config.to_json()).unwrap();
    edit(&mut v);
    serde_json::to_vec(&v).unwrap()
}

fn config_field(e: &PolicyError) -> &str {
    match e {
        PolicyError::Config { field, .. } => field,
        other => panic!("expected a Config error, got {other:?}"),
    }
}

// ---------------------------------------------------------------- 0. configuration

#[wasm_bindgen_test(unsupported = test)]
fn example_json_parses_with_defaults_and_round_trips() {
    let mean: Vec<String> = (0..104).map(|i| format!("{}", i as f32 * 0.01)).collect();
    let std: Vec<String> = (0..104).map(|_| "1.5".to_string()).collect();
    let text = format!(
        r#"{{
          "format": "dcbf-model", "version": 1, "kind": "dcbf",
          "layers": [104, 128, 256, 64, 16, 2], "activation": "relu",
          "input_mean": [{}], "input_std": [{}],
          "output_scale": [1.0, 0.5],
          "theta_p": {{ "mode": "head", "min": 0.1 }},
          "gains": {{ "p": [2.0, 3.0] }},
          "training": {{ "solver": "adam", "seed": 3, "nested": {{ "anything": [1, "x"] }} }}
        }}"#,
        mean.join(","),
        std.join(",")
    );
    let c = ModelConfig::from_json(text.as_bytes()).unwrap();
    assert_eq!(c.kind, Kind::Dcbf);
    assert_eq!(c.theta_p, ThetaP::Head { min: 0.1 });
    assert_eq!(c.gains.p, [2.0, 3.0]);
    assert_eq!(c.output_scale, Some(vec![1.0, 0.5]));
    assert_eq!(c.training.as_ref().unwrap()["solver"], "adam");
    assert_eq!(ModelConfig::from_json(c.to_json().as_bytes()).unwrap(), c);

    // Optional fields omitted: defaults.
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    for key in ["output_scale", "theta_p", "gains", "training"] {
        v.as_object_mut().unwrap().remove(key);
    }
    let c = ModelConfig::from_json(&serde_json::to_vec(&v).unwrap()).unwrap();
    assert_eq!(c.output_scale, None);
    assert_eq!(c.theta_p, ThetaP::Fixed { value: 2.0 });
    assert_eq!(c.gains.p, [2.0, 2.0]);
    assert_eq!(c.training, None);
    assert_eq!(ModelConfig::from_json(c.to_json().as_bytes()).unwrap(), c);
}

#[wasm_bindgen_test(unsupported = test)]
fn default_shapes_are_valid() {
    for kind in [Kind::Dcbf, Kind::Node] {
        let c = ModelConfig::default_shape(kind);
        c.validate().unwrap();
        assert_eq!(c.layers, vec![104, 128, 256, 64, 16, 2]);
        assert_eq!(c.format, FORMAT);
        assert_eq!(c.version, VERSION);
    }
    assert_eq!(
        ModelConfig::default_shape(Kind::Dcbf).theta_p,
        ThetaP::Head { min: 0.1 }
    );
    assert_eq!(
        ModelConfig::default_shape(Kind::Node).theta_p,
        ThetaP::Fixed { value: 2.0 }
    );
}

// ---------------------------------------------------------------- 1. round trip

#[wasm_bindgen_test(unsupported = test)]
fn round_trip_is_bit_identical() {
    let mut tanh_node = ModelConfig::default_shape(Kind::Node);
    tanh_node.activation = Activation::Tanh;
    tanh_node.output_scale = Some(vec![0.5, 2.0]);
    for (config, seed) in [(ModelConfig::default_shape(Kind::Dcbf), 7), (tanh_node, 8)] {
        let mut original = Policy::random(config.clone(), seed).unwrap();
        let st = original.to_safetensors().unwrap();
        let json = original.config().to_json();
        let mut loaded = Policy::from_bytes(json.as_bytes(), &st).unwrap();
        assert_eq!(loaded.config(), &config);
        assert_eq!(loaded.to_safetensors().unwrap(), st);
        let mut rng = Rng(seed + 100);
        for _ in 0..20 {
            let x = rng.vec(original.input_dim(), -3.0, 3.0);
            let a = original.forward(&x).unwrap();
            let b = loaded.forward(&x).unwrap();
            assert_eq!(a.y.map(f32::to_bits), b.y.map(f32::to_bits));
            assert_eq!(a.theta_p.to_bits(), b.theta_p.to_bits());
        }
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn random_is_deterministic_and_pytorch_scaled() {
    let config = ModelConfig::default_shape(Kind::Dcbf);
    let a = Policy::random(config.clone(), 1)
        .unwrap()
        .to_safetensors()
        .unwrap();
    let b = Policy::random(config.clone(), 1)
        .unwrap()
        .to_safetensors()
        .unwrap();
    let c = Policy::random(config, 2).unwrap().to_safetensors().unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);
    // Every value of l1 (fan-in 128) lies within 1/sqrt(128).
    let st = safetensors::SafeTensors::deserialize(&a).unwrap();
    let w = st.tensor("l1.weight").unwrap();
    assert_eq!(w.shape(), &[256, 128]);
    let bound = 1.0 / 128f32.sqrt();
    let values: Vec<f32> = w
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    assert!(values.iter().all(|v| v.abs() <= bound));
    assert!(values.iter().any(|v| v.abs() > 0.9 * bound));
}

// ---------------------------------------------------------------- 2. f64 reference

#[wasm_bindgen_test(unsupported = test)]
fn forward_matches_f64_reference() {
    let shapes: [&[usize]; 3] = [&[104, 128, 256, 64, 16, 2], &[5, 7, 3, 2], &[3, 2]];
    let mut case = 0;
    for shape in shapes {
        for activation in [Activation::Relu, Activation::Tanh] {
            let mut thetas = vec![ThetaP::Fixed { value: 1.5 }];
            if shape.len() > 2 {
                thetas.push(ThetaP::Head { min: 0.25 });
            }
            for theta_p in thetas {
                case += 1;
                let net = RefNet::new(shape, activation, theta_p, 1000 + case);
                let mut policy = net.policy();
                let mut rng = Rng(case);
                for _ in 0..10 {
                    let x = raw_input(&mut rng, &net.config);
                    let out = policy.forward(&x).unwrap();
                    let (y, z) = net.forward64(&x);
                    let what = format!("{shape:?} {activation:?} {theta_p:?}");
                    assert_close(out.y[0], y[0], &what);
                    assert_close(out.y[1], y[1], &what);
                    match theta_p {
                        ThetaP::Head { min } => {
                            assert!(out.theta_p >= min);
                            let expected = f64::from(min) + softplus64(z.unwrap());
                            assert_close(out.theta_p, expected, &what);
                        }
                        ThetaP::Fixed { value } => assert_eq!(out.theta_p, value),
                    }
                }
            }
        }
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn theta_head_softplus_is_stable_at_extremes() {
    for bias in [-60.0f32, -30.0, 30.0, 60.0] {
        let mut net = RefNet::new(&[4, 3, 2], Activation::Tanh, ThetaP::Head { min: 0.1 }, 5);
        net.head.as_mut().unwrap().1 = bias;
        let mut policy = net.policy();
        let x = raw_input(&mut Rng(9), &net.config);
        let out = policy.forward(&x).unwrap();
        let (_, z) = net.forward64(&x);
        assert!(out.theta_p.is_finite() && out.theta_p >= 0.1, "{out:?}");
        assert_close(out.theta_p, 0.1 + softplus64(z.unwrap()), "softplus");
    }
}

// ---------------------------------------------------------------- 3. prefix fast path

#[wasm_bindgen_test(unsupported = test)]
fn forward_with_prefix_equals_forward() {
    let net = RefNet::new(
        &[104, 128, 256, 64, 16, 2],
        Activation::Relu,
        ThetaP::Head { min: 0.1 },
        77,
    );
    let mut policy = net.policy();
    let mut rng = Rng(3);
    assert_eq!(
        policy.forward_with_prefix(&[0.0; 4]),
        Err(PolicyError::PrefixNotSet)
    );
    for k in [0, 1, 3, 100, 101, 104] {
        let x = raw_input(&mut rng, &net.config);
        policy.set_prefix(&x[..k]).unwrap();
        for _ in 0..5 {
            let mut x = x.clone();
            let rest = raw_input(&mut rng, &net.config);
            x[k..].copy_from_slice(&rest[k..]);
            let fast = policy.forward_with_prefix(&x[k..]).unwrap();
            let full = policy.forward(&x).unwrap();
            // Designed to be bit-identical; the contract is 1e-5 relative.
            assert_eq!(fast, full, "prefix length {k}");
            for j in 0..2 {
                assert_close(fast.y[j], f64::from(full.y[j]), "prefix");
            }
        }
    }
    // Changing the prefix changes the output.
    let x = raw_input(&mut rng, &net.config);
    policy.set_prefix(&x[..100]).unwrap();
    let a = policy.forward_with_prefix(&x[100..]).unwrap();
    let mut other = x[..100].to_vec();
    other.iter_mut().for_each(|v| *v += 1.0);
    policy.set_prefix(&other).unwrap();
    let b = policy.forward_with_prefix(&x[100..]).unwrap();
    assert_ne!(a, b);
    // Wrong lengths, non-finite values; a failed set_prefix discards the old prefix.
    assert_eq!(
        policy.forward_with_prefix(&x[99..]),
        Err(PolicyError::Input {
            expected: 4,
            found: 5
        })
    );
    let mut bad = x[100..].to_vec();
    bad[2] = f32::NAN;
    assert_eq!(
        policy.forward_with_prefix(&bad),
        Err(PolicyError::NonFiniteInput { index: 102 })
    );
    assert_eq!(
        policy.set_prefix(&[0.0; 105]),
        Err(PolicyError::PrefixTooLong {
            max: 104,
            found: 105
        })
    );
    assert_eq!(
        policy.forward_with_prefix(&x[100..]),
        Err(PolicyError::PrefixNotSet)
    );
    let mut bad = x[..100].to_vec();
    bad[7] = f32::INFINITY;
    assert_eq!(
        policy.set_prefix(&bad),
        Err(PolicyError::NonFiniteInput { index: 7 })
    );
    assert_eq!(
        policy.forward_with_prefix(&x[100..]),
        Err(PolicyError::PrefixNotSet)
    );
    policy.set_prefix(&x[..100]).unwrap();
    assert_eq!(policy.forward_with_prefix(&x[100..]).unwrap(), a);
}

#[wasm_bindgen_test(unsupported = test)]
fn the_observation_is_recorded_only_when_it_is_not_the_papers() {
    let x = [10.0, -1.5, 0.05, 19.0];
    let u = [0.01, -0.3];
    assert_eq!(Observation::Paper.state_dim(), 4);
    assert_eq!(Observation::Lane.state_dim(), 5);
    assert_eq!(
        Observation::Paper.inputs(&x, &u)[..4],
        [0.01f32, -0.3, 0.05, 19.0]
    );
    assert_eq!(
        Observation::Lane.inputs(&x, &u)[..5],
        [0.01f32, -0.3, -1.5, 0.05, 19.0]
    );
    // The paper's observation is the default and is not written, so older files read the
    // same and the paper's models are written as before.
    let paper = ModelConfig::default_shape(Kind::Dcbf);
    assert!(!paper.to_json().contains("observation"));
    let mut lane = paper.clone();
    lane.observation = Observation::Lane;
    lane.layers[0] = 105;
    lane.input_mean = vec![0.0; 105];
    lane.input_std = vec![1.0; 105];
    let text = lane.to_json();
    assert!(text.contains("\"observation\": \"lane\""), "{text}");
    assert_eq!(ModelConfig::from_json(text.as_bytes()).unwrap(), lane);
    // An unknown observation. (A count of inputs that does not fit the observation is the
    // runner's check: the simulator and the trainer name it.)
    let err = ModelConfig::from_json(text.replace("\"lane\"", "\"radar\"").as_bytes()).unwrap_err();
    assert!(matches!(err, PolicyError::Json { .. }), "{err}");
}

#[wasm_bindgen_test(unsupported = test)]
fn every_kernel_sums_in_the_documented_order_to_the_last_bit() {
    assert!(Kernel::best().available());
    for k in [Kernel::Portable, Kernel::Avx2] {
        assert_eq!(Kernel::parse(k.name()), Some(k));
    }
    assert_eq!(Kernel::parse("sse"), None);
    // Widths on and off the kernels' blocks (4 and 8 inputs per pass, 4 and 8 lanes).
    let shapes: [&[usize]; 5] = [
        &[104, 128, 256, 64, 16, 2],
        &[13, 9, 17, 2],
        &[5, 3, 2],
        &[37, 8, 24, 2],
        &[8, 31, 7, 2],
    ];
    for (s, layers) in shapes.into_iter().enumerate() {
        for activation in [Activation::Relu, Activation::Tanh] {
            let net = RefNet::new(layers, activation, ThetaP::Head { min: 0.1 }, 40 + s as u64);
            let mut portable = net.policy();
            portable.set_kernel(Kernel::Portable).unwrap();
            assert_eq!(portable.kernel(), Kernel::Portable);
            let mut best = net.policy();
            assert_eq!(best.kernel(), Kernel::best());
            let mut rng = Rng(9 + s as u64);
            for _ in 0..20 {
                let x = raw_input(&mut rng, &net.config);
                let want = net.forward32(&x);
                let a = portable.forward(&x).unwrap();
                let b = best.forward(&x).unwrap();
                for j in 0..2 {
                    assert_eq!(a.y[j].to_bits(), want[j].to_bits(), "{layers:?} y[{j}]");
                }
                assert_eq!(a, b, "{layers:?}: {:?} against portable", best.kernel());
                // A prefix cached by one kernel and finished by the other.
                let k = layers[0] / 2;
                portable.set_prefix(&x[..k]).unwrap();
                portable.set_kernel(best.kernel()).unwrap();
                assert_eq!(portable.forward_with_prefix(&x[k..]).unwrap(), a);
                portable.set_kernel(Kernel::Portable).unwrap();
            }
        }
    }
    // A kernel the CPU lacks is refused and the policy keeps its own.
    let mut policy = small_net().policy();
    let before = policy.kernel();
    if !Kernel::Avx2.available() {
        assert_eq!(
            policy.set_kernel(Kernel::Avx2),
            Err(PolicyError::KernelUnavailable { kernel: "avx2" })
        );
        assert_eq!(policy.kernel(), before);
    }
}

// ---------------------------------------------------------------- 4. bad files

#[wasm_bindgen_test(unsupported = test)]
fn bad_safetensors_bytes_are_typed_errors() {
    let net = small_net();
    let json = net.json();
    let good = write_safetensors(&net.tensors());
    Policy::from_bytes(&json, &good).unwrap();
    for bytes in [
        &good[..good.len() - 3],
        &good[..10],
        &b"garbage bytes, not a model"[..],
        &[][..],
    ] {
        assert!(
            matches!(load_err(&json, bytes), PolicyError::Safetensors { .. }),
            "{:?}",
            load_err(&json, bytes)
        );
    }
}

#[wasm_bindgen_test(unsupported = test)]
fn bad_tensors_are_named() {
    let net = small_net();
    let json = net.json();
    let with = |edit: &dyn Fn(&mut Vec<RawTensor>)| {
        let mut t = net.tensors();
        edit(&mut t);
        load_err(&json, &write_safetensors(&t))
    };
    assert_eq!(
        with(&|t| t.retain(|x| x.0 != "l1.bias")),
        PolicyError::MissingTensor {
            name: "l1.bias".into()
        }
    );
    assert_eq!(
        with(&|t| {
            t[0].2 = vec![4, 3];
        }),
        PolicyError::Shape {
            name: "l0.weight".into(),
            expected: vec![3, 4],
            found: vec![4, 3]
        }
    );
    assert_eq!(
        with(&|t| {
            t[2] = ("l1.weight".into(), "F64", vec![2, 3], le64(&net.weights[1]));
        }),
        PolicyError::Dtype {
            name: "l1.weight".into(),
            found: "F64".into()
        }
    );
    assert_eq!(
        with(&|t| t.push(("l9.weight".into(), "F32", vec![1], le32(&[1.0])))),
        PolicyError::UnexpectedTensor {
            name: "l9.weight".into()
        }
    );
    assert_eq!(
        with(&|t| {
            let mut w = net.weights[1].clone();
            w[4] = f32::NAN;
            t[2].3 = le32(&w);
        }),
        PolicyError::NonFinite {
            name: "l1.weight".into(),
            index: 4
        }
    );
    assert_eq!(
        with(&|t| {
            t[1].3 = le32(&[1.0, f32::INFINITY, 0.0]);
        }),
        PolicyError::NonFinite {
            name: "l0.bias".into(),
            index: 1
        }
    );
    // Head mode without head tensors.
    assert_eq!(
        with(&|t| t.retain(|x| !x.0.starts_with("theta_head"))),
        PolicyError::MissingTensor {
            name: "theta_head.weight".into()
        }
    );
    // Fixed mode with head tensors.
    let fixed = json_with(|v| v["theta_p"] = serde_json::json!({"mode": "fixed", "value": 2.0}));
    assert_eq!(
        load_err(&fixed, &write_safetensors(&net.tensors())),
        PolicyError::UnexpectedTensor {
            name: "theta_head.bias".into()
        }
    );
    // The message names the tensor.
    let e = with(&|t| t.retain(|x| x.0 != "l1.bias"));
    assert!(e.to_string().contains("l1.bias"), "{e}");
}

#[wasm_bindgen_test(unsupported = test)]
fn bad_json_is_a_typed_error() {
    let st = write_safetensors(&small_net().tensors());
    let err = |json: &[u8]| load_err(json, &st);

    assert!(matches!(err(b"{\"format\": "), PolicyError::Json { .. }));
    assert!(matches!(err(b""), PolicyError::Json { .. }));
    let unknown_top = json_with(|v| v["layerz"] = serde_json::json!([4, 3, 2]));
    match err(&unknown_top) {
        PolicyError::Json { reason } => assert!(reason.contains("layerz"), "{reason}"),
        other => panic!("{other:?}"),
    }
    let unknown_theta = json_with(|v| v["theta_p"]["minimum"] = serde_json::json!(0.1));
    match err(&unknown_theta) {
        PolicyError::Json { reason } => assert!(reason.contains("minimum"), "{reason}"),
        other => panic!("{other:?}"),
    }
    let unknown_gains = json_with(|v| v["gains"] = serde_json::json!({"p": [1.0, 1.0], "q": 1}));
    match err(&unknown_gains) {
        PolicyError::Json { reason } => assert!(reason.contains('q'), "{reason}"),
        other => panic!("{other:?}"),
    }
    let bad_mode = json_with(|v| v["theta_p"] = serde_json::json!({"mode": "learned"}));
    assert!(matches!(err(&bad_mode), PolicyError::Json { .. }));
    let bad_activation = json_with(|v| v["activation"] = serde_json::json!("gelu"));
    assert!(matches!(err(&bad_activation), PolicyError::Json { .. }));
    assert_eq!(
        err(&json_with(|v| v["format"] = serde_json::json!("onnx"))),
        PolicyError::Format {
            found: "onnx".into()
        }
    );
    // A newer version is reported as such even when it has fields this version does not know.
    let v2 = json_with(|v| {
        v["version"] = serde_json::json!(2);
        v["new_field"] = serde_json::json!(true);
    });
    assert_eq!(err(&v2), PolicyError::Version { found: 2 });
}

#[wasm_bindgen_test(unsupported = test)]
fn invalid_config_values_name_the_field() {
    let st = write_safetensors(&small_net().tensors());
    let field = |edit: fn(&mut serde_json::Value)| {
        config_field(&load_err(&json_with(edit), &st)).to_owned()
    };

    assert_eq!(
        field(|v| v["layers"] = serde_json::json!([5, 3, 2])),
        "input_mean"
    );
    assert_eq!(
        field(|v| v["input_std"][2] = serde_json::json!(0.0)),
        "input_std[2]"
    );
    assert_eq!(
        field(|v| v["input_std"][1] = serde_json::json!(-1.0)),
        "input_std[1]"
    );
    // 1e39 overflows f32: serde_json rejects it while parsing when its `float_roundtrip` feature
    // is on (as in this workspace), or it arrives as +inf and validation rejects it.
    match load_err(
        &json_with(|v| v["input_std"][0] = serde_json::json!(1e39)),
        &st,
    ) {
        PolicyError::Json { reason } => assert!(reason.contains("out of range"), "{reason}"),
        PolicyError::Config { field, .. } => assert_eq!(field, "input_std[0]"),
        other => panic!("expected the overflow to be rejected, got {other:?}"),
    }
    assert_eq!(
        field(|v| v["layers"] = serde_json::json!([4, 3, 3])),
        "layers"
    );
    assert_eq!(field(|v| v["layers"] = serde_json::json!([4])), "layers");
    assert_eq!(
        field(|v| v["layers"] = serde_json::json!([4, 0, 2])),
        "layers[1]"
    );
    assert_eq!(
        field(|v| v["output_scale"] = serde_json::json!([1.0])),
        "output_scale"
    );
    assert_eq!(
        field(|v| v["theta_p"]["min"] = serde_json::json!(-0.1)),
        "theta_p.min"
    );
    assert_eq!(
        field(|v| v["theta_p"] = serde_json::json!({"mode": "fixed", "value": 0.0})),
        "theta_p.value"
    );
    assert_eq!(
        field(|v| v["gains"]["p"][1] = serde_json::json!(0.0)),
        "gains.p[1]"
    );
    assert_eq!(
        field(|v| {
            v["layers"] = serde_json::json!([4, 2]);
        }),
        "theta_p"
    );

    // NaN cannot be written in JSON; validate() catches it in a config built in code.
    let mut c = small_net().config;
    c.input_std[3] = f32::NAN;
    assert_eq!(config_field(&c.validate().unwrap_err()), "input_std[3]");
    let mut c = small_net().config;
    c.input_mean[0] = f32::INFINITY;
    assert_eq!(config_field(&c.validate().unwrap_err()), "input_mean[0]");
    assert!(Policy::random(c, 0).is_err());
}

#[wasm_bindgen_test(unsupported = test)]
fn random_garbage_never_panics() {
    let net = small_net();
    let json = net.json();
    let good = write_safetensors(&net.tensors());
    let mut rng = Rng(0xDEAD_BEEF);
    for _ in 0..2000 {
        let len = (rng.next() % 200) as usize;
        let garbage: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
        assert!(Policy::from_bytes(&json, &garbage).is_err());
        assert!(Policy::from_bytes(&garbage, &good).is_err());
        // A plausible length prefix followed by garbage.
        let mut framed = (len as u64).to_le_bytes().to_vec();
        framed.extend_from_slice(&garbage);
        assert!(Policy::from_bytes(&json, &framed).is_err());
        // A valid file with a few bytes changed: loads or fails, never panics.
        let mut mutated = good.clone();
        for _ in 0..1 + rng.next() % 3 {
            let i = (rng.next() as usize) % mutated.len();
            mutated[i] = rng.next() as u8;
        }
        if let Ok(mut p) = Policy::from_bytes(&json, &mutated) {
            assert!(p.forward(&[0.0; 4]).is_ok());
        }
    }
}

// ---------------------------------------------------------------- 5. bad inputs

#[wasm_bindgen_test(unsupported = test)]
fn bad_inputs_are_errors_and_the_policy_keeps_working() {
    let net = small_net();
    let mut policy = net.policy();
    let x = [0.5, -1.0, 2.0, 0.0];
    let before = policy.forward(&x).unwrap();
    assert_eq!(
        policy.forward(&x[..3]),
        Err(PolicyError::Input {
            expected: 4,
            found: 3
        })
    );
    assert_eq!(
        policy.forward(&[0.0; 5]),
        Err(PolicyError::Input {
            expected: 4,
            found: 5
        })
    );
    assert_eq!(
        policy.forward(&[0.0, 0.0, f32::NAN, 0.0]),
        Err(PolicyError::NonFiniteInput { index: 2 })
    );
    assert_eq!(
        policy.forward(&[f32::NEG_INFINITY, 0.0, 0.0, 0.0]),
        Err(PolicyError::NonFiniteInput { index: 0 })
    );
    assert_eq!(policy.forward(&x).unwrap(), before);
}

// ---------------------------------------------------------------- 6. no allocation per call

#[wasm_bindgen_test(unsupported = test)]
fn evaluation_does_not_reallocate_scratch() {
    let mut policy = Policy::random(ModelConfig::default_shape(Kind::Dcbf), 4).unwrap();
    let layout = policy.scratch_layout();
    assert_eq!(layout.len(), 1 + 5 + 1);
    let mut rng = Rng(12);
    for _ in 0..100 {
        let x = rng.vec(104, -2.0, 2.0);
        policy.forward(&x).unwrap();
        policy.set_prefix(&x[..100]).unwrap();
        policy.forward_with_prefix(&x[100..]).unwrap();
        let _ = policy.forward(&x[..50]);
        assert_eq!(policy.scratch_layout(), layout);
    }
}
