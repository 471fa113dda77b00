//! Shared pieces of the fuzz targets: numbers that break numerics, JSON text with such
//! numbers, and a safetensors writer that can lie in its header.
//!
//! Every target reads its first input byte as a mode: even bytes feed the rest of the input to
//! the parser as it is (so the seed corpus and libFuzzer's byte mutations reach it), odd bytes
//! build a structured input from the rest with [`arbitrary`] (valid shapes with hostile numbers).

use arbitrary::{Result, Unstructured};
use std::fmt::Write as _;

/// Numbers that break numerics: signed zeros, the extremes of `f64`, subnormals, values around
/// the case study's magnitudes, NaN and the infinities.
pub const SPECIAL_F64: &[f64] = &[
    0.0,
    -0.0,
    1.0,
    -1.0,
    0.5,
    2.0,
    1e-300,
    -1e-300,
    1e300,
    -1e300,
    f64::MAX,
    f64::MIN,
    f64::MIN_POSITIVE,
    5e-324,
    -5e-324,
    f64::EPSILON,
    1e-12,
    1e12,
    1e154,
    1e155,
    1e-154,
    3.4e38,
    1.5707963267948966,
    f64::NAN,
    f64::INFINITY,
    f64::NEG_INFINITY,
];

/// Whether the environment asks the targets to say what each input did
/// (`DCBF_FUZZ_VERBOSE=1`, for checking that the seeds parse).
pub fn verbose() -> bool {
    static V: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *V.get_or_init(|| std::env::var_os("DCBF_FUZZ_VERBOSE").is_some())
}

/// Any `f64`: a special value, one in `[-scale, scale]`, or raw bits.
pub fn any_f64(u: &mut Unstructured<'_>, scale: f64) -> Result<f64> {
    Ok(match u.int_in_range(0u8..=9)? {
        0..=2 => *u.choose(SPECIAL_F64)?,
        3 => f64::from_bits(u.arbitrary()?),
        _ => {
            let t = f64::from(u.arbitrary::<u16>()?) / f64::from(u16::MAX);
            (2.0 * t - 1.0) * scale
        }
    })
}

/// A finite `f64` (a special finite value, one in `[-scale, scale]`, or finite raw bits).
pub fn finite_f64(u: &mut Unstructured<'_>, scale: f64) -> Result<f64> {
    let v = any_f64(u, scale)?;
    Ok(if v.is_finite() { v } else { scale })
}

/// A finite `f64` in `[lo, hi]` most of the time, anything finite otherwise.
pub fn f64_in(u: &mut Unstructured<'_>, lo: f64, hi: f64) -> Result<f64> {
    if u.ratio(1u8, 8)? {
        return finite_f64(u, hi.abs().max(lo.abs()));
    }
    let t = f64::from(u.arbitrary::<u16>()?) / f64::from(u16::MAX);
    Ok(lo + (hi - lo) * t)
}

/// JSON text for a number: usually a plausible value in `[-scale, scale]`, sometimes an extreme
/// one, an out-of-range literal (`1e999`), a huge integer, or something that is not a number.
pub fn json_number(u: &mut Unstructured<'_>, scale: f64) -> Result<String> {
    Ok(match u.int_in_range(0u8..=31)? {
        0 => (*u.choose(&[
            "1e999",
            "-1e999",
            "1e-999",
            "NaN",
            "Infinity",
            "-0",
            "null",
            "\"1\"",
            "true",
            "18446744073709551616",
            "-9223372036854775809",
            "1.7976931348623157e308",
            "2.2250738585072014e-308",
            "4.9e-324",
            "[]",
            "{}",
        ])?)
        .to_owned(),
        1..=3 => {
            let v = *u.choose(SPECIAL_F64)?;
            if v.is_finite() {
                format!("{v:e}")
            } else {
                "1e999".to_owned()
            }
        }
        4 => format!("{}", u.arbitrary::<i64>()?),
        _ => {
            let t = f64::from(u.arbitrary::<u16>()?) / f64::from(u16::MAX);
            format!("{}", (2.0 * t - 1.0) * scale)
        }
    })
}

/// An `f32` for tensor data: mostly moderate, sometimes extreme, NaN or infinite.
pub fn any_f32(u: &mut Unstructured<'_>) -> Result<f32> {
    Ok(match u.int_in_range(0u8..=15)? {
        0 => *u.choose(&[
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::MAX,
            f32::MIN,
            f32::MIN_POSITIVE,
            1e-45,
            -0.0,
            1e30,
            -1e30,
        ])?,
        1 => f32::from_bits(u.arbitrary()?),
        _ => {
            let t = f32::from(u.arbitrary::<u16>()?) / f32::from(u16::MAX);
            2.0 * t - 1.0
        }
    })
}

/// One entry of a safetensors header, written exactly as given (so it can lie).
#[derive(Clone, Debug)]
pub struct RawTensor {
    /// The key.
    pub name: String,
    /// The dtype string (`F32`, `F64`, `BF16`, …, or garbage).
    pub dtype: String,
    /// The shape as written.
    pub shape: Vec<u64>,
    /// The bytes appended to the data section for this tensor.
    pub data: Vec<u8>,
    /// `data_offsets` to write instead of the true ones.
    pub offsets: Option<(u64, u64)>,
}

impl RawTensor {
    /// An honest tensor.
    pub fn new(name: &str, dtype: &str, shape: &[u64], data: Vec<u8>) -> Self {
        Self {
            name: name.to_owned(),
            dtype: dtype.to_owned(),
            shape: shape.to_vec(),
            data,
            offsets: None,
        }
    }
}

/// Little-endian bytes of `f32` values.
pub fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// Little-endian bytes of `f64` values.
pub fn f64_bytes(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// Bytes of a safetensors file: `u64` header length, the JSON header, the data section.
/// `header_len` overrides the length prefix; `trailer` is appended to the header text.
pub fn safetensors_bytes(tensors: &[RawTensor], header_len: Option<u64>, trailer: &str) -> Vec<u8> {
    let mut header = String::from("{");
    let mut data = Vec::new();
    for (i, t) in tensors.iter().enumerate() {
        let start = data.len() as u64;
        data.extend_from_slice(&t.data);
        let (a, b) = t.offsets.unwrap_or((start, data.len() as u64));
        if i > 0 {
            header.push(',');
        }
        let shape: Vec<String> = t.shape.iter().map(u64::to_string).collect();
        let _ = write!(
            header,
            "{}:{{\"dtype\":\"{}\",\"shape\":[{}],\"data_offsets\":[{a},{b}]}}",
            serde_json::Value::String(t.name.clone()),
            t.dtype,
            shape.join(",")
        );
    }
    header.push_str(trailer);
    header.push('}');
    // safetensors pads the header with spaces to a multiple of 8.
    while header.len() % 8 != 0 {
        header.push(' ');
    }
    let len = header_len.unwrap_or(header.len() as u64);
    let mut out = len.to_le_bytes().to_vec();
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(&data);
    out
}

/// A hostile edit of one tensor: wrong dtype, wrong or huge shape, non-finite data, truncated
/// data, lying offsets — or, eleven times in twelve, nothing (so valid files stay reachable).
pub fn mutate_tensor(u: &mut Unstructured<'_>, t: &mut RawTensor, elem: usize) -> Result<()> {
    match u.int_in_range(0u8..=95)? {
        0 => {
            t.dtype = (*u.choose(&[
                "F64", "F16", "BF16", "I8", "U8", "I32", "I64", "BOOL", "F8_E4M3", "F32 ", "f32",
                "",
            ])?)
            .to_owned()
        }
        1 => {
            let i = u.choose_index(t.shape.len().max(1))?;
            let v = *u.choose(&[
                0,
                1,
                2,
                u64::from(u32::MAX),
                1 << 40,
                1 << 62,
                u64::MAX,
                (usize::MAX / 4) as u64 + 1,
            ])?;
            if i < t.shape.len() {
                t.shape[i] = v;
            } else {
                t.shape.push(v);
            }
        }
        2 => t.shape.push(u.int_in_range(0..=3)?),
        3 => {
            t.shape.pop();
        }
        4 if elem > 0 && t.data.len() >= elem => {
            let k = u.choose_index(t.data.len() / elem)?;
            let bad: &[u8] = if elem == 4 {
                &[0x00, 0x00, 0xc0, 0x7f]
            } else {
                &[0, 0, 0, 0, 0, 0, 0xf0, 0x7f]
            };
            t.data[k * elem..(k + 1) * elem].copy_from_slice(bad);
        }
        5 => {
            let keep = u.int_in_range(0..=t.data.len())?;
            t.data.truncate(keep);
        }
        6 => t.offsets = Some((u.arbitrary()?, u.arbitrary()?)),
        7 => {
            let extra = u.int_in_range(1..=16)?;
            t.data.extend(std::iter::repeat_n(0u8, extra));
        }
        _ => {}
    }
    Ok(())
}
