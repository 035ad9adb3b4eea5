"""The peer a user would otherwise write: h5py + pyarrow, LIBERO HDF5 -> Parquet.

Writes the same columns as `raidstore ingest libero` (episodes and steps, frames as
raw bytes, action as fixed_size_list<float32, 7>, proprio as list<float64>), one
Parquet file per source, snappy, vectorised with numpy (no per-row Python loops).
Usage: ingest_peer.py SRC_DIR OUT_DIR
"""
import glob
import hashlib
import json
import os
import sys
import time

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq


def sha256(path):
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def list_f64(a):
    a = np.ascontiguousarray(a, dtype=np.float64)
    n, w = a.shape if a.ndim == 2 else (a.shape[0], 1)
    offsets = pa.array(np.arange(0, (n + 1) * w, w, dtype=np.int32))
    return pa.ListArray.from_arrays(offsets, pa.array(a.reshape(-1)))


def frames(a):
    n = a.shape[0]
    size = int(np.prod(a.shape[1:]))
    data = pa.py_buffer(np.ascontiguousarray(a).reshape(-1))
    offsets = pa.py_buffer(np.arange(0, (n + 1) * size, size, dtype=np.int32))
    return pa.Array.from_buffers(pa.binary(), n, [None, offsets, data])


def ingest(path, out_dir):
    digest = sha256(path)
    f = h5py.File(path, "r")
    data = f["data"]
    attrs = {k: (v if isinstance(v, str) else v.tolist() if hasattr(v, "tolist") else v) for k, v in data.attrs.items()}
    bddl = attrs.get("bddl_file_name", "")
    task = os.path.splitext(os.path.basename(bddl))[0]
    dataset = os.path.basename(os.path.dirname(bddl))
    language = json.loads(attrs.get("problem_info", "{}")).get("language_instruction", "")
    keys = sorted((k for k in data if k.startswith("demo_")), key=lambda k: int(k[5:]))
    ep_rows, step_tables = [], []
    for key in keys:
        g = data[key]
        actions = g["actions"][:]
        n = actions.shape[0]
        if n == 0 or actions.shape[1] != 7 or not np.isfinite(actions).all():
            raise ValueError(f"{path}: data/{key}/actions invalid")
        eid = hashlib.sha256(f"{digest}\0{key}".encode()).hexdigest()[:32]
        av = g["obs/agentview_rgb"][:]
        eye = g["obs/eye_in_hand_rgb"][:]
        cols = {
            "episode_id": pa.array([eid] * n),
            "step": pa.array(np.arange(n, dtype=np.int64)),
            "action": pa.FixedSizeListArray.from_arrays(pa.array(actions.astype(np.float32).reshape(-1)), 7),
            "joint_states": list_f64(g["obs/joint_states"][:]),
            "gripper_states": list_f64(g["obs/gripper_states"][:]),
            "ee_pos": list_f64(g["obs/ee_pos"][:]),
            "ee_ori": list_f64(g["obs/ee_ori"][:]),
            "ee_states": list_f64(g["obs/ee_states"][:]),
            "robot_states": list_f64(g["robot_states"][:]),
            "states": list_f64(g["states"][:]),
            "reward": pa.array(g["rewards"][:].astype(np.float32)),
            "done": pa.array(g["dones"][:].astype(bool)),
            "is_first": pa.array(np.arange(n) == 0),
            "is_last": pa.array(np.arange(n) == n - 1),
            "agentview_rgb": frames(av),
            "eye_in_hand_rgb": frames(eye),
            "image_height": pa.array(np.full(n, av.shape[1], dtype=np.int32)),
            "image_width": pa.array(np.full(n, av.shape[2], dtype=np.int32)),
        }
        step_tables.append(pa.table(cols))
        demo_attrs = {k: (v if isinstance(v, str) else v.tolist() if hasattr(v, "tolist") else v) for k, v in g.attrs.items()}
        ep_rows.append(
            dict(episode_id=eid, dataset=dataset, task_index=attrs.get("raidstore_task_index"), task_name=task,
                 language=language, source_uri=os.path.abspath(path), source_sha256=digest,
                 source_format="libero_hdf5", demo_key=key, n_steps=n, fps=20.0,
                 image_convention=attrs.get("macros_image_convention", "opengl"),
                 attrs=json.dumps({"file": attrs, "demo": demo_attrs}, default=int))
        )
    stem = os.path.splitext(os.path.basename(path))[0]
    pq.write_table(pa.concat_tables(step_tables), f"{out_dir}/steps-{stem}.parquet", compression="snappy",
                   use_dictionary=["episode_id"], write_statistics=["episode_id", "step"], row_group_size=1024)
    pq.write_table(pa.Table.from_pylist(ep_rows), f"{out_dir}/episodes-{stem}.parquet", compression="snappy")
    return sum(t.num_rows for t in step_tables)


def main():
    src, out = sys.argv[1], sys.argv[2]
    os.makedirs(out, exist_ok=True)
    files = sorted(glob.glob(f"{src}/**/*.hdf5", recursive=True))
    t0 = time.perf_counter()
    steps = sum(ingest(p, out) for p in files)
    dt = time.perf_counter() - t0
    mb = sum(os.path.getsize(p) for p in files) / 1e6
    print(json.dumps({"files": len(files), "steps": steps, "mb": round(mb, 1), "seconds": round(dt, 3), "mb_per_s": round(mb / dt, 1)}))


if __name__ == "__main__":
    main()
