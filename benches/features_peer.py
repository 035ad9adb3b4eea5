"""The peer a user would otherwise write: pyarrow + Pillow + numpy + onnxruntime-Python.

Does the whole featurisation job `raidstore features` does, for an ONNX encoder
spec: reads the store's `steps` and `episodes` Parquet files (pyarrow), decodes each
frame (raw HxWx3 bytes), turns bottom-up (`opengl`) frames upright, resizes with
Pillow (the spec's filter: BOX for `area`), scales, normalises with mean/std, lays
the batch out NCHW/NHWC, runs onnxruntime (CPU, default threads) in batches, and
writes (episode_id, step, feat fixed_size_list<float32, D>) to one Parquet file.
Batches are streamed (pyarrow record batches of BATCH rows), not loaded at once.
Prints one JSON line: {"frames": n, "seconds": s, "frames_per_s": f}.

Usage: features_peer.py STORE_DIR SPEC OUT.parquet BATCH
"""
import json
import os
import sys
import time
import tomllib

import numpy as np
import onnxruntime as ort
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq
from PIL import Image

FILTERS = {
    "nearest": Image.Resampling.NEAREST,
    "bilinear": Image.Resampling.BILINEAR,
    "bicubic": Image.Resampling.BICUBIC,
    "lanczos3": Image.Resampling.LANCZOS,
    "area": Image.Resampling.BOX,
}


def load_spec(path):
    with open(path, "rb") as f:
        spec = tomllib.load(f) if path.endswith(".toml") else json.load(f)
    spec["model"] = os.path.join(os.path.dirname(os.path.abspath(path)), spec["model"])
    return spec


def preprocess(frames, heights, widths, bottom_up, spec):
    h_out, w_out = spec["resize"]["size"]
    flt = FILTERS[spec["resize"].get("filter", "bicubic")]
    scale = np.float32(spec.get("scale", 1.0 / 255.0))
    mean = np.array(spec.get("mean", [0.0, 0.0, 0.0]), dtype=np.float32)
    std = np.array(spec.get("std", [1.0, 1.0, 1.0]), dtype=np.float32)
    out = np.empty((len(frames), h_out, w_out, 3), dtype=np.float32)
    for i, (buf, h, w, flip) in enumerate(zip(frames, heights, widths, bottom_up)):
        img = np.frombuffer(buf, dtype=np.uint8).reshape(h, w, 3)
        if flip:
            img = img[::-1]
        out[i] = np.asarray(Image.fromarray(img).resize((w_out, h_out), flt), dtype=np.float32)
    out = (out * scale - mean) / std
    if spec.get("layout", "nchw") == "nchw":
        out = out.transpose(0, 3, 1, 2)
    return np.ascontiguousarray(out)


def main():
    store, spec_path, out_path, batch = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    started = time.perf_counter()
    spec = load_spec(spec_path)
    sess = ort.InferenceSession(spec["model"], providers=["CPUExecutionProvider"])
    episodes = ds.dataset(os.path.join(store, "tables/episodes"), format="parquet")
    conv = episodes.to_table(columns=["episode_id", "image_convention"]).to_pydict()
    bottom_up = {e: c == "opengl" for e, c in zip(conv["episode_id"], conv["image_convention"])}
    steps = ds.dataset(os.path.join(store, "tables/steps"), format="parquet")
    cols = ["episode_id", "step", "agentview_rgb", "image_height", "image_width"]
    dim = spec["dim"]
    schema = pa.schema([("episode_id", pa.string()), ("step", pa.int64()), ("feat", pa.list_(pa.float32(), dim))])
    n = 0
    with pq.ParquetWriter(out_path, schema) as writer:
        for rb in steps.to_batches(columns=cols, batch_size=batch):
            if rb.num_rows == 0:
                continue
            ids = rb.column("episode_id").to_pylist()
            x = preprocess(
                rb.column("agentview_rgb").to_pylist(),
                rb.column("image_height").to_pylist(),
                rb.column("image_width").to_pylist(),
                [bottom_up[e] for e in ids],
                spec,
            )
            (y,) = sess.run([spec["output"]], {spec["input"]: x})
            y = np.ascontiguousarray(y.reshape(len(ids), -1), dtype=np.float32)
            assert y.shape[1] == dim, (y.shape, dim)
            feat = pa.FixedSizeListArray.from_arrays(pa.array(y.reshape(-1)), dim)
            writer.write_batch(pa.record_batch([pa.array(ids), rb.column("step"), feat], schema=schema))
            n += rb.num_rows
    seconds = time.perf_counter() - started
    print(json.dumps({"frames": n, "seconds": round(seconds, 4), "frames_per_s": round(n / seconds, 2)}))


if __name__ == "__main__":
    main()
