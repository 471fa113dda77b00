//! The trainer's dataset readers: `EpisodeData::from_safetensors(bytes, steps, rays, what)` on
//! arbitrary bytes and on episode files with hostile edits, and the manifest
//! (`serde_json::from_slice::<Manifest>`) on arbitrary bytes and on manifest-shaped JSON.
//!
//! Properties: never a panic; an episode that loads has arrays of exactly the announced
//! lengths, only finite values, and writes back (`to_safetensors`) to bytes that load to the same
//! episode; a manifest that parses serialises to JSON that parses to the same manifest.
//!
//! Raw input layouts: mode 0: `[0] [steps, u16 LE] [rays, u16 LE] [safetensors]`;
//! mode 2: `[2] [manifest.json]`.
#![no_main]

use arbitrary::{Result, Unstructured};
use dcbf_fuzz::{any_f32, any_f64, f32_bytes, f64_bytes, json_number, mutate_tensor};
use dcbf_fuzz::{safetensors_bytes, RawTensor};
use dcbf_trainer::dataset::{EpisodeData, Manifest};
use libfuzzer_sys::fuzz_target;

fn check_episode(bytes: &[u8], steps: usize, rays: usize) {
    let loaded = EpisodeData::from_safetensors(bytes, steps, rays, "episode");
    if dcbf_fuzz::verbose() {
        eprintln!(
            "dataset_loader episode: {:?}",
            loaded.as_ref().map(EpisodeData::steps)
        );
    }
    let Ok(ep) = loaded else {
        return;
    };
    assert_eq!(Some(ep.lidar.len()), steps.checked_mul(rays));
    assert_eq!(ep.state.len(), steps * 4);
    assert_eq!(ep.obstacle.len(), steps * 3);
    assert_eq!(ep.u.len(), steps * 2);
    assert_eq!(ep.u_next.len(), steps * 2);
    assert_eq!(ep.t.len(), steps);
    assert!(ep.lidar.iter().all(|v| v.is_finite()), "non-finite lidar");
    let f64s = [&ep.state, &ep.obstacle, &ep.u, &ep.u_next, &ep.t];
    assert!(
        f64s.iter().all(|a| a.iter().all(|v| v.is_finite()))
            && ep.u_start.iter().all(|v| v.is_finite()),
        "non-finite value"
    );
    let again = ep.to_safetensors(rays).expect("a loaded episode writes");
    let back = EpisodeData::from_safetensors(&again, steps, rays, "again")
        .unwrap_or_else(|e| panic!("a written episode does not load: {e:#}"));
    assert_eq!(back, ep);
}

/// An episode file of `steps` × `rays` with hostile values and edits.
fn structured_episode(u: &mut Unstructured<'_>) -> Result<(Vec<u8>, usize, usize)> {
    let steps = u.int_in_range(0..=6)?;
    let rays = u.int_in_range(0..=8)?;
    let f64s = |u: &mut Unstructured<'_>, n: usize| -> Result<Vec<u8>> {
        let v: Vec<f64> = (0..n).map(|_| any_f64(u, 50.0)).collect::<Result<_>>()?;
        Ok(f64_bytes(&v))
    };
    let s = steps as u64;
    let lidar: Vec<f32> = (0..steps * rays)
        .map(|_| any_f32(u))
        .collect::<Result<_>>()?;
    let mut tensors = vec![
        RawTensor::new("lidar", "F32", &[s, rays as u64], f32_bytes(&lidar)),
        RawTensor::new("obstacle", "F64", &[s, 3], f64s(u, steps * 3)?),
        RawTensor::new("state", "F64", &[s, 4], f64s(u, steps * 4)?),
        RawTensor::new("t", "F64", &[s], f64s(u, steps)?),
        RawTensor::new("u", "F64", &[s, 2], f64s(u, steps * 2)?),
        RawTensor::new("u_next", "F64", &[s, 2], f64s(u, steps * 2)?),
    ];
    // Files written before `u_start` existed hold the six tensors above.
    if u.ratio(3u8, 4)? {
        tensors.push(RawTensor::new("u_start", "F64", &[2], f64s(u, 2)?));
    }
    for t in &mut tensors {
        let elem = if t.dtype == "F32" { 4 } else { 8 };
        mutate_tensor(u, t, elem)?;
    }
    if u.ratio(1u8, 10)? {
        let i = u.choose_index(tensors.len())?;
        tensors.remove(i);
    }
    if u.ratio(1u8, 10)? {
        tensors.push(RawTensor::new("extra", "F64", &[1], f64_bytes(&[0.0])));
    }
    let header_len = if u.ratio(1u8, 24)? {
        Some(*u.choose(&[0, 3, u64::MAX, 1 << 40, 100_000_001])?)
    } else {
        None
    };
    let bytes = safetensors_bytes(&tensors, header_len, "");
    // The caller's expectation: usually the true size, sometimes another (or absurd) one.
    let (es, er) = match u.int_in_range(0u8..=9)? {
        0 => (u.arbitrary()?, u.arbitrary()?),
        1 => (usize::MAX, rays),
        _ => (steps, rays),
    };
    Ok((bytes, es, er))
}

fn check_manifest(bytes: &[u8]) {
    let parsed = serde_json::from_slice::<Manifest>(bytes);
    if dcbf_fuzz::verbose() {
        eprintln!(
            "dataset_loader manifest: {:?}",
            parsed.as_ref().map(|m| m.files.len())
        );
    }
    if let Ok(m) = parsed {
        let text = serde_json::to_vec(&m).expect("a manifest serialises");
        let back: Manifest = serde_json::from_slice(&text)
            .unwrap_or_else(|e| panic!("a written manifest does not parse: {e}"));
        assert_eq!(back, m);
    }
}

/// Manifest-shaped JSON with hostile numbers and now and then a wrong key.
fn structured_manifest(u: &mut Unstructured<'_>) -> Result<String> {
    let mut f = Vec::new();
    let mut num = |u: &mut Unstructured<'_>, key: &str, scale: f64| -> Result<()> {
        if u.ratio(15u8, 16)? {
            f.push(format!("\"{key}\": {}", json_number(u, scale)?));
        }
        Ok(())
    };
    for (key, scale) in [
        ("version", 2.0),
        ("episodes", 300.0),
        ("steps", 200.0),
        ("rays", 200.0),
        ("lidar_range", 50.0),
        ("dt", 1.0),
        ("seed", 1e9),
        ("horizon", 40.0),
    ] {
        num(u, key, scale)?;
    }
    f.push("\"format\": \"dcbf-dataset\"".to_owned());
    if u.ratio(1u8, 2)? {
        f.push("\"scenarios_sha256\": \"ab\"".to_owned());
    }
    if u.ratio(1u8, 30)? {
        f.push("\"extra\": 1".to_owned());
    }
    let n = u.int_in_range(0..=3)?;
    let mut files = Vec::new();
    for i in 0..n {
        let mut e = vec![
            format!("\"name\": \"episodes/{i:04}.safetensors\""),
            "\"sha256\": \"00\"".to_owned(),
        ];
        for (key, scale) in [
            ("min_b", 1e3),
            ("max_bound_violation", 1.0),
            ("fallbacks", 10.0),
        ] {
            if u.ratio(15u8, 16)? {
                e.push(format!("\"{key}\": {}", json_number(u, scale)?));
            }
        }
        e.push(format!("\"overtaken\": {}", u.arbitrary::<bool>()?));
        files.push(format!("{{{}}}", e.join(", ")));
    }
    f.push(format!("\"files\": [{}]", files.join(", ")));
    u.choose_index(f.len()).map(|i| {
        let last = f.len() - 1;
        f.swap(i, last);
    })?;
    Ok(format!("{{{}}}", f.join(", ")))
}

fuzz_target!(|data: &[u8]| {
    let Some((&mode, rest)) = data.split_first() else {
        return;
    };
    match mode % 4 {
        0 => {
            let Some((head, body)) = rest.split_first_chunk::<4>() else {
                return;
            };
            let steps = u16::from_le_bytes([head[0], head[1]]) as usize;
            let rays = u16::from_le_bytes([head[2], head[3]]) as usize;
            check_episode(body, steps, rays);
        }
        1 => {
            let mut u = Unstructured::new(rest);
            if let Ok((bytes, steps, rays)) = structured_episode(&mut u) {
                check_episode(&bytes, steps, rays);
            }
        }
        2 => check_manifest(rest),
        _ => {
            let mut u = Unstructured::new(rest);
            if let Ok(text) = structured_manifest(&mut u) {
                check_manifest(text.as_bytes());
            }
        }
    }
});
