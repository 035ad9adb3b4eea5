"""Writes the tiny ONNX models the tests run through ONNX Runtime.

Built with the `onnx` package's helpers (no deep-learning framework), from fixed
seeds, so the files are reproducible:

  tiny_convnet.onnx  image (N,3,64,64) f32 -> Conv3x3/2 -> ReLU -> Conv3x3/2 -> ReLU
                     -> GlobalAveragePool -> Flatten -> Gemm -> feature (N,32)
  tiny_tokens.onnx   the same convs, output kept as tokens (N,256,16) for pooling tests
  nan_convnet.onnx   tiny_convnet followed by Log(-1 - ReLU(x)): every output is NaN

Run: .venv/bin/python tests/data/onnx/make_tiny_convnet.py   (writes next to itself)
"""

import os

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

HERE = os.path.dirname(os.path.abspath(__file__))
OPSET = 17


def weights(seed):
    rng = np.random.default_rng(seed)
    return {
        "w1": (rng.standard_normal((8, 3, 3, 3)) * 0.3).astype(np.float32),
        "b1": (rng.standard_normal(8) * 0.1).astype(np.float32),
        "w2": (rng.standard_normal((16, 8, 3, 3)) * 0.2).astype(np.float32),
        "b2": (rng.standard_normal(16) * 0.1).astype(np.float32),
        "w3": (rng.standard_normal((16, 32)) * 0.5).astype(np.float32),
        "b3": (rng.standard_normal(32) * 0.1).astype(np.float32),
    }


def conv_trunk(w):
    return [
        helper.make_node("Conv", ["image", "w1", "b1"], ["c1"], kernel_shape=[3, 3], strides=[2, 2], pads=[1, 1, 1, 1]),
        helper.make_node("Relu", ["c1"], ["r1"]),
        helper.make_node("Conv", ["r1", "w2", "b2"], ["c2"], kernel_shape=[3, 3], strides=[2, 2], pads=[1, 1, 1, 1]),
        helper.make_node("Relu", ["c2"], ["r2"]),
    ]


def save(name, nodes, inits, out_name, out_shape):
    graph = helper.make_graph(
        nodes,
        name,
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, ["N", 3, 64, 64])],
        [helper.make_tensor_value_info(out_name, TensorProto.FLOAT, out_shape)],
        initializer=[numpy_helper.from_array(v, k) for k, v in inits.items()],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="raidstore-tests")
    model.ir_version = 8
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, os.path.join(HERE, name))


def main():
    w = weights(0)
    head = [
        helper.make_node("GlobalAveragePool", ["r2"], ["gap"]),
        helper.make_node("Flatten", ["gap"], ["flat"], axis=1),
        helper.make_node("Gemm", ["flat", "w3", "b3"], ["feature"]),
    ]
    save("tiny_convnet.onnx", conv_trunk(w) + head, w, "feature", ["N", 32])

    tok = {k: v for k, v in w.items() if k in ("w1", "b1", "w2", "b2")}
    tok["shape"] = np.array([0, 16, 256], dtype=np.int64)
    tokens = [
        helper.make_node("Reshape", ["r2", "shape"], ["flat"]),
        helper.make_node("Transpose", ["flat"], ["tokens"], perm=[0, 2, 1]),
    ]
    save("tiny_tokens.onnx", conv_trunk(w) + tokens, tok, "tokens", ["N", 256, 16])

    nan = dict(w)
    nan["minus_one"] = np.array([-1.0], dtype=np.float32)
    poison = head[:-1] + [
        helper.make_node("Gemm", ["flat", "w3", "b3"], ["pre"]),
        helper.make_node("Relu", ["pre"], ["pos"]),
        helper.make_node("Sub", ["minus_one", "pos"], ["neg"]),
        helper.make_node("Log", ["neg"], ["feature"]),
    ]
    save("nan_convnet.onnx", conv_trunk(w) + poison, nan, "feature", ["N", 32])


if __name__ == "__main__":
    main()
