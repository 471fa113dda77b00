#!/usr/bin/env python3
"""Writes the committed seed corpus, fuzz/corpus/<target>/seed-*, in each target's input layout
(first byte: the mode; see the header of each fuzz_targets/*.rs).

Valid examples: a scenario file as `trainer scenarios` writes it, the shipped model at
www/models/dcbf and a small one, a small dataset episode and its manifest; plus a few
deterministic random inputs for the structured modes. Re-run it after changing a layout:
    python3 fuzz/make_seeds.py
"""
import json
import pathlib
import random
import struct

ROOT = pathlib.Path(__file__).resolve().parent
CORPUS = ROOT / "corpus"
MODEL = ROOT.parent / "www" / "models" / "dcbf"
rng = random.Random(0)


def write(target, name, data):
    d = CORPUS / target
    d.mkdir(parents=True, exist_ok=True)
    (d / f"seed-{name}").write_bytes(data)


def safetensors(tensors):
    """tensors: list of (name, dtype, shape, bytes), written in this order."""
    header, data = {}, b""
    for name, dtype, shape, raw in tensors:
        header[name] = {"dtype": dtype, "shape": shape,
                        "data_offsets": [len(data), len(data) + len(raw)]}
        data += raw
    text = json.dumps(header, separators=(",", ":"))
    text += " " * (-len(text) % 8)
    return struct.pack("<Q", len(text)) + text.encode() + data


def f32s(values):
    return struct.pack(f"<{len(values)}f", *values)


def f64s(values):
    return struct.pack(f"<{len(values)}d", *values)


def structured(target, modes, count=3, size=256):
    for mode in modes:
        for k in range(count):
            write(target, f"mode{mode}-{k}", bytes([mode]) + rng.randbytes(size))


# scenario_parser: [0][json] and [1][arbitrary]
doc = {"scenarios": [{"ego": {"px": -30, "py": 0, "theta": 0, "v": 20},
                      "obstacle": {"x": 0, "y": 0, "v": 10}, "seed": 7}]}
write("scenario_parser", "doc", b"\0" + json.dumps(doc).encode())
full = {"scenarios": [
    {"ego": {"px": -35.2, "py": 0.8, "theta": 0.05, "v": 18.5, "delta": 0.0, "a": 0.0},
     "obstacle": {"x": 0.0, "y": 0.0, "v": 9.5}, "seed": 0},
    {"ego": {"px": -28.0, "py": -1.2, "theta": -0.02, "v": 22.0, "delta": 0.1, "a": -1.0},
     "obstacle": {"x": 0.0, "y": 0.0, "v": 11.0}, "seed": 1,
     "extra_obstacles": [{"x": 40.0, "y": 0.0, "v": 8.0}]},
    {"ego": {"px": -40.0, "py": 0.0}},
]}
write("scenario_parser", "trainer", b"\0" + json.dumps(full, indent=2).encode())
structured("scenario_parser", [1])

# model_loader: [0][u32 json length][u32 safetensors length][json][safetensors][input bytes], [1] small generated, [3] shipped edited
def model(json_bytes, st_bytes):
    return b"\0" + struct.pack("<II", len(json_bytes), len(st_bytes)) + json_bytes + st_bytes


write("model_loader", "shipped",
      model((MODEL / "model.json").read_bytes(), (MODEL / "model.safetensors").read_bytes()))
small = {"format": "dcbf-model", "version": 1, "kind": "dcbf", "layers": [3, 4, 2],
         "activation": "tanh", "input_mean": [0.0, 1.0, -1.0], "input_std": [1.0, 2.0, 0.5],
         "output_scale": [0.1, 1.5], "theta_p": {"mode": "head", "min": 0.1},
         "gains": {"p": [2.0, 2.0]}}
w = lambda n: [rng.uniform(-0.5, 0.5) for _ in range(n)]
small_st = safetensors([
    ("l0.weight", "F32", [4, 3], f32s(w(12))), ("l0.bias", "F32", [4], f32s(w(4))),
    ("l1.weight", "F32", [2, 4], f32s(w(8))), ("l1.bias", "F32", [2], f32s(w(2))),
    ("theta_head.weight", "F32", [1, 4], f32s(w(4))), ("theta_head.bias", "F32", [1], f32s(w(1))),
])
write("model_loader", "small-head", model(json.dumps(small).encode(), small_st) + rng.randbytes(16))
fixed = dict(small, kind="node", layers=[3, 2], activation="relu",
             theta_p={"mode": "fixed", "value": 2.0})
fixed_st = safetensors([("l0.weight", "F32", [2, 3], f32s(w(6))),
                        ("l0.bias", "F32", [2], f32s(w(2)))])
write("model_loader", "small-fixed", model(json.dumps(fixed).encode(), fixed_st) + rng.randbytes(16))
structured("model_loader", [1, 3])

# dataset_loader: [0][steps u16][rays u16][safetensors], [1] structured episode,
# [2][manifest.json], [3] structured manifest
steps, rays = 3, 5
episode = safetensors([
    ("lidar", "F32", [steps, rays], f32s([rng.uniform(0, 30) for _ in range(steps * rays)])),
    ("obstacle", "F64", [steps, 3], f64s([v for k in range(steps) for v in (1.0 * k, 0.0, 10.0)])),
    ("state", "F64", [steps, 4], f64s([v for k in range(steps) for v in (-30.0 + 2.0 * k, 0.1, 0.0, 20.0)])),
    ("t", "F64", [steps], f64s([0.0, 0.1, 0.2])),
    ("u", "F64", [steps, 2], f64s([0.01, 0.5] * steps)),
    ("u_next", "F64", [steps, 2], f64s([0.02, 0.4] * steps)),
])
write("dataset_loader", "episode", b"\0" + struct.pack("<HH", steps, rays) + episode)
manifest = {"format": "dcbf-dataset", "version": 1, "episodes": 1, "steps": steps,
            "rays": rays, "lidar_range": 30.0, "dt": 0.1, "seed": 0, "scenarios_sha256": None,
            "horizon": 20, "files": [{"name": "episodes/0000.safetensors",
                                      "sha256": "0" * 64, "min_b": 12.5,
                                      "max_bound_violation": 0.0, "overtaken": True,
                                      "fallbacks": 0}]}
write("dataset_loader", "manifest", b"\2" + json.dumps(manifest, indent=2).encode())
structured("dataset_loader", [1, 3])

# qp_layer: [0] QP problems, [1] the filter
structured("qp_layer", [0, 1], count=4, size=512)
