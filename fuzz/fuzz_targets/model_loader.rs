//! `dcbf_core::policy::Policy::from_bytes(json, safetensors)` on arbitrary bytes split in two, on
//! small generated models and on the shipped model, each with hostile edits (shapes, dtypes,
//! NaNs, extra and missing tensors, huge dims and lying offsets in the safetensors header).
//!
//! Properties: loading never panics; a loaded policy's `forward` on a finite input returns a
//! finite output with `ϑp ≥ min` or a typed error, never a panic; `forward_with_prefix` agrees
//! with `forward` bit for bit; `to_safetensors` + `to_json` load back to the same network.
//!
//! Raw input layout: `[mode (even)] [json length, u32 LE] [safetensors length, u32 LE] [json]
//! [safetensors] [bytes for the forward pass's input]`.
#![no_main]

use arbitrary::{Result, Unstructured};
use dcbf_core::policy::{Policy, PolicyError, ThetaP};
use dcbf_fuzz::{any_f32, f32_bytes, json_number, mutate_tensor, safetensors_bytes, RawTensor};
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;

const SHIPPED_JSON: &[u8] = include_bytes!("../../www/models/dcbf/model.json");
const SHIPPED_ST: &[u8] = include_bytes!("../../www/models/dcbf/model.safetensors");

/// The shipped model's tensors, in header order.
fn shipped_tensors() -> &'static [RawTensor] {
    static T: OnceLock<Vec<RawTensor>> = OnceLock::new();
    T.get_or_init(|| {
        let n = u64::from_le_bytes(SHIPPED_ST[..8].try_into().unwrap()) as usize;
        let header: serde_json::Map<String, serde_json::Value> =
            serde_json::from_slice(&SHIPPED_ST[8..8 + n]).unwrap();
        let data = &SHIPPED_ST[8 + n..];
        header
            .iter()
            .filter(|(k, _)| *k != "__metadata__")
            .map(|(name, v)| {
                let off = &v["data_offsets"];
                let (a, b) = (off[0].as_u64().unwrap(), off[1].as_u64().unwrap());
                RawTensor::new(
                    name,
                    v["dtype"].as_str().unwrap(),
                    &v["shape"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|d| d.as_u64().unwrap())
                        .collect::<Vec<_>>(),
                    data[a as usize..b as usize].to_vec(),
                )
            })
            .collect()
    })
}

/// Random dims, mostly small, sometimes absurd.
fn width(u: &mut Unstructured<'_>) -> Result<usize> {
    Ok(if u.ratio(1u8, 16)? {
        *u.choose(&[0, 1 << 20, 1 << 33, usize::MAX / 2, usize::MAX])?
    } else {
        u.int_in_range(1..=6)?
    })
}

fn json_array(u: &mut Unstructured<'_>, len: usize, scale: f64, positive: bool) -> Result<String> {
    let mut items = Vec::with_capacity(len);
    for _ in 0..len {
        let mut v = json_number(u, scale)?;
        if positive && !v.starts_with('-') && u.ratio(3u8, 4)? {
            v = format!("{}", 0.1 + f64::from(u.arbitrary::<u8>()?) / 16.0);
        }
        items.push(v);
    }
    Ok(format!("[{}]", items.join(",")))
}

/// A small model: its `model.json` text and its tensors (before edits).
fn small_model(u: &mut Unstructured<'_>) -> Result<(String, Vec<RawTensor>)> {
    let depth = u.int_in_range(2..=4)?;
    let mut layers: Vec<usize> = (0..depth).map(|_| width(u)).collect::<Result<_>>()?;
    if u.ratio(15u8, 16)? {
        *layers.last_mut().unwrap() = 2;
    }
    let head = depth >= 3 && u.ratio(1u8, 2)?;
    let input = layers[0].min(64);
    let input_len = if u.ratio(15u8, 16)? {
        input
    } else {
        u.int_in_range(0..=8)?
    };
    let mut f = vec![
        format!(
            "\"format\": \"{}\"",
            if u.ratio(31u8, 32)? {
                "dcbf-model"
            } else {
                "other"
            }
        ),
        format!(
            "\"version\": {}",
            if u.ratio(31u8, 32)? { "1" } else { "2" }
        ),
        format!("\"kind\": \"{}\"", u.choose(&["dcbf", "node", "mpc"])?),
        format!(
            "\"layers\": [{}]",
            layers
                .iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(",")
        ),
        format!(
            "\"activation\": \"{}\"",
            u.choose(&["relu", "tanh", "relu", "gelu"])?
        ),
        format!("\"input_mean\": {}", json_array(u, input_len, 30.0, false)?),
        format!("\"input_std\": {}", json_array(u, input_len, 10.0, true)?),
    ];
    if u.ratio(1u8, 2)? {
        f.push(format!(
            "\"output_scale\": {}",
            json_array(u, 2, 2.0, false)?
        ));
    }
    if head {
        f.push(format!(
            "\"theta_p\": {{\"mode\": \"head\", \"min\": {}}}",
            json_number(u, 1.0)?
        ));
    } else if u.ratio(1u8, 2)? {
        f.push(format!(
            "\"theta_p\": {{\"mode\": \"fixed\", \"value\": {}}}",
            json_number(u, 4.0)?
        ));
    }
    if u.ratio(1u8, 4)? {
        f.push(format!(
            "\"gains\": {{\"p\": {}}}",
            json_array(u, 2, 4.0, true)?
        ));
    }
    if u.ratio(1u8, 8)? {
        f.push("\"training\": {\"seed\": 1, \"nested\": [null, {}]}".to_owned());
    }
    let mut tensors = Vec::new();
    let mut push = |u: &mut Unstructured<'_>, name: String, shape: Vec<u64>| -> Result<()> {
        let count = shape.iter().try_fold(1u64, |a, &d| a.checked_mul(d));
        let n = match count {
            Some(c) if c <= 4096 => c as usize,
            _ => u.int_in_range(0..=4)?,
        };
        let values: Vec<f32> = (0..n).map(|_| any_f32(u)).collect::<Result<_>>()?;
        tensors.push(RawTensor::new(&name, "F32", &shape, f32_bytes(&values)));
        Ok(())
    };
    for (i, pair) in layers.windows(2).enumerate() {
        push(
            u,
            format!("l{i}.weight"),
            vec![pair[1] as u64, pair[0] as u64],
        )?;
        push(u, format!("l{i}.bias"), vec![pair[1] as u64])?;
    }
    if head || u.ratio(1u8, 16)? {
        let hidden = layers[layers.len().saturating_sub(2)] as u64;
        push(u, "theta_head.weight".to_owned(), vec![1, hidden])?;
        push(u, "theta_head.bias".to_owned(), vec![1])?;
    }
    Ok((format!("{{{}}}", f.join(", ")), tensors))
}

/// Hostile edits to a tensor list, then its bytes.
fn edit(u: &mut Unstructured<'_>, mut tensors: Vec<RawTensor>) -> Result<Vec<u8>> {
    for t in &mut tensors {
        mutate_tensor(u, t, 4)?;
    }
    if !tensors.is_empty() && u.ratio(1u8, 12)? {
        let i = u.choose_index(tensors.len())?;
        tensors.remove(i);
    }
    if u.ratio(1u8, 12)? {
        let name = u.choose(&["l9.weight", "extra", "l0.bias", "theta_head.bias", ""])?;
        tensors.push(RawTensor::new(name, "F32", &[1], f32_bytes(&[1.0])));
    }
    if tensors.len() > 1 && u.ratio(1u8, 12)? {
        let (i, j) = (
            u.choose_index(tensors.len())?,
            u.choose_index(tensors.len())?,
        );
        tensors.swap(i, j);
    }
    let header_len = if u.ratio(1u8, 24)? {
        Some(*u.choose(&[0, 1, 7, u64::MAX, 1 << 40, 100_000_001])?)
    } else {
        None
    };
    let trailer = if u.ratio(1u8, 12)? {
        *u.choose(&[
            ",\"__metadata__\":{\"format\":\"pt\"}",
            ",\"__metadata__\":{\"a\":1}",
            ",\"__metadata__\":null",
            ",",
            "]",
        ])?
    } else {
        ""
    };
    Ok(safetensors_bytes(&tensors, header_len, trailer))
}

/// A finite input of length `n`, with extremes now and then.
fn input(u: &mut Unstructured<'_>, n: usize) -> Result<Vec<f32>> {
    (0..n)
        .map(|_| {
            let v = if u.ratio(1u8, 4)? {
                any_f32(u)?
            } else {
                f32::from(u.arbitrary::<i8>()?) * 0.5
            };
            Ok(if v.is_finite() { v } else { 3.0e38 })
        })
        .collect()
}

fn check(policy: &mut Policy, u: &mut Unstructured<'_>) -> Result<()> {
    let n = policy.input_dim();
    let x = input(u, n)?;
    let out = policy.forward(&x);
    if dcbf_fuzz::verbose() {
        eprintln!("model_loader forward({x:?}) = {out:?}");
    }
    if let Ok(o) = &out {
        assert!(
            o.y.iter().all(|v| v.is_finite()) && o.theta_p.is_finite(),
            "forward on a finite input gave a non-finite output {o:?}"
        );
        let min = match policy.config().theta_p {
            ThetaP::Head { min } => min,
            ThetaP::Fixed { value } => value,
        };
        assert!(
            o.theta_p >= min,
            "theta_p {} below its minimum {min}",
            o.theta_p
        );
    }
    let k = u.int_in_range(0..=n)?;
    policy.set_prefix(&x[..k]).expect("a finite prefix");
    let split = policy.forward_with_prefix(&x[k..]);
    match (&out, &split) {
        (Ok(a), Ok(b)) => assert!(
            a.y.map(f32::to_bits) == b.y.map(f32::to_bits)
                && a.theta_p.to_bits() == b.theta_p.to_bits(),
            "forward_with_prefix({k}) differs from forward: {a:?} vs {b:?}"
        ),
        (Err(_), Err(_)) => {}
        _ => panic!("forward {out:?} but forward_with_prefix({k}) {split:?}"),
    }
    let bytes = policy.to_safetensors().expect("a loaded policy exports");
    let json = policy.config().to_json();
    let mut again = Policy::from_bytes(json.as_bytes(), &bytes)
        .unwrap_or_else(|e| panic!("exported model does not load again: {e}"));
    let out2 = again.forward(&x);
    match (&out, &out2) {
        (Ok(a), Ok(b)) => assert!(
            a.y.map(f32::to_bits) == b.y.map(f32::to_bits)
                && a.theta_p.to_bits() == b.theta_p.to_bits(),
            "reloaded model differs: {a:?} vs {b:?}"
        ),
        (Err(a), Err(b)) => assert_eq!(a, b),
        _ => panic!("forward {out:?} but the reloaded model's {out2:?}"),
    }
    Ok(())
}

fn run(u: &mut Unstructured<'_>, json: &[u8], st: &[u8]) {
    let loaded = Policy::from_bytes(json, st);
    if dcbf_fuzz::verbose() {
        eprintln!(
            "model_loader: {:?}",
            loaded.as_ref().map(|p| p.config().layers.clone())
        );
    }
    if let Ok(mut policy) = loaded {
        let _ = check(&mut policy, u);
    } else if let Err(PolicyError::Input { .. } | PolicyError::NonFiniteInput { .. }) = loaded {
        panic!("loading reported an inference error: {loaded:?}");
    }
}

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    match mode % 4 {
        0 | 2 => {
            let (json_len, st_len, body) = match rest.split_first_chunk::<8>() {
                Some((head, body)) => (
                    u32::from_le_bytes([head[0], head[1], head[2], head[3]]) as usize,
                    u32::from_le_bytes([head[4], head[5], head[6], head[7]]) as usize,
                    body,
                ),
                None => (0, 0, rest),
            };
            let (json, body) = body.split_at(json_len.min(body.len()));
            let (st, tail) = body.split_at(st_len.min(body.len()));
            // The input of the forward pass is drawn from what follows the two files.
            let mut u = Unstructured::new(tail);
            run(&mut u, json, st);
        }
        1 => {
            let mut u = Unstructured::new(rest);
            let Ok((json, tensors)) = small_model(&mut u) else {
                return;
            };
            let Ok(st) = edit(&mut u, tensors) else {
                return;
            };
            run(&mut u, json.as_bytes(), &st);
        }
        _ => {
            let mut u = Unstructured::new(rest);
            let Ok(st) = edit(&mut u, shipped_tensors().to_vec()) else {
                return;
            };
            let mut json = SHIPPED_JSON.to_vec();
            if u.ratio(1u8, 8).unwrap_or(false) {
                // Cut the JSON short or change one byte of it.
                let at = u.choose_index(json.len()).unwrap_or(0);
                match u.arbitrary::<u8>().unwrap_or(0) {
                    0 => json.truncate(at),
                    b => json[at] = b,
                }
            }
            run(&mut u, &json, &st);
        }
    }
});
