"""What the encoder export scripts share: exporting an image -> feature module to ONNX,
and checking ONNX Runtime's output against PyTorch's before a spec is written."""

import json
import warnings

import numpy as np
import torch


def export(model, out_path, size):
    """Writes `model` as ONNX (opset 17, input `image` (N, 3, size, size), output
    `feature`, dynamic batch) to `out_path`."""
    dummy = torch.zeros(2, 3, size, size)
    # The exporter warns about what it cannot fold (same-padding slices, the legacy
    # TorchScript path); the check below is what says whether the export is right.
    warnings.filterwarnings("ignore", category=UserWarning, module="torch.onnx")
    warnings.filterwarnings("ignore", category=DeprecationWarning, message=".*legacy TorchScript")
    torch.onnx.export(
        model,
        (dummy,),
        out_path,
        input_names=["image"],
        output_names=["feature"],
        dynamic_axes={"image": {0: "batch"}, "feature": {0: "batch"}},
        opset_version=17,
        dynamo=False,
    )


def check(model, onnx_path, size, tolerance, seed=0, batch=3):
    """ONNX Runtime against PyTorch on normalised random images; fails above `tolerance`."""
    import onnxruntime as ort

    x = torch.from_numpy(np.random.default_rng(seed).standard_normal((batch, 3, size, size)).astype(np.float32))
    with torch.no_grad():
        want = model(x).numpy()
    sess = ort.InferenceSession(onnx_path, providers=["CPUExecutionProvider"])
    (got,) = sess.run(["feature"], {"image": x.numpy()})
    diff = float(np.abs(got - want).max())
    print(json.dumps({"check": "onnxruntime vs torch", "batch": batch, "max_abs_diff": diff, "tolerance": tolerance}))
    if not diff <= tolerance:
        raise SystemExit(f"ONNX Runtime output differs from PyTorch by {diff} > {tolerance}")


IMAGENET_MEAN = [0.485, 0.456, 0.406]
IMAGENET_STD = [0.229, 0.224, 0.225]


def imagenet_spec(name, model_file, dim, size, resize_filter):
    """The encoder spec of an exported model that takes upright frames, resized to
    size x size with `resize_filter`, scaled to [0, 1] and ImageNet-normalised (NCHW),
    and outputs `feature` (N, dim)."""
    return {
        "name": name,
        "model": model_file,
        "input": "image",
        "layout": "nchw",
        "output": "feature",
        "dim": dim,
        "resize": {"size": [size, size], "filter": resize_filter},
        "scale": 1.0 / 255.0,
        "mean": IMAGENET_MEAN,
        "std": IMAGENET_STD,
        "orientation": "upright",
        "pooling": "none",
    }
