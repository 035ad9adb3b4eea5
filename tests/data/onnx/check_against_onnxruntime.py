"""Recomputes features with onnxruntime-Python and compares them with raidstore's.

Usage: check_against_onnxruntime.py ROWS.parquet MODEL.onnx
ROWS.parquet holds, per step: feat (raidstore's output), frame (raw HxWx3 bytes),
image_height, image_width, image_convention. Preprocessing is done here with numpy,
independently of the Rust code, as tiny_convnet.toml specifies: flip bottom-up
frames upright, area-resize to 64x64 (integer factor: block means), x/255, ImageNet
mean/std, NCHW. Prints JSON {"rows": n, "max_abs_diff": d}.
"""

import json
import sys

import numpy as np
import onnxruntime as ort
import pyarrow.parquet as pq

MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
SIZE = 64


def preprocess(frame, h, w, convention):
    img = np.frombuffer(frame, dtype=np.uint8).reshape(h, w, 3).astype(np.float32) / 255.0
    if convention == "opengl":
        img = img[::-1]
    fy, fx = h // SIZE, w // SIZE
    assert fy * SIZE == h and fx * SIZE == w, "test frames must be an integer multiple of 64"
    img = img.reshape(SIZE, fy, SIZE, fx, 3).mean(axis=(1, 3))
    img = (img * 255.0 * (1.0 / 255.0) - MEAN) / STD
    return img.transpose(2, 0, 1).astype(np.float32)


def main():
    rows = pq.read_table(sys.argv[1]).to_pylist()
    sess = ort.InferenceSession(sys.argv[2], providers=["CPUExecutionProvider"])
    x = np.stack([preprocess(r["frame"], r["image_height"], r["image_width"], r["image_convention"]) for r in rows])
    (want,) = sess.run(["feature"], {"image": x})
    got = np.array([r["feat"] for r in rows], dtype=np.float32)
    assert got.shape == want.shape, (got.shape, want.shape)
    print(json.dumps({"rows": len(rows), "max_abs_diff": float(np.abs(got - want).max())}))


if __name__ == "__main__":
    main()
