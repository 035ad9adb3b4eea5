"""The peer for MCAP ingest: the Python `mcap-ros2-support` reader decoding the same
logs into the same step columns (latest sample at or before each image stamp),
written to Parquet with pyarrow. Usage: mcap_peer.py SRC_DIR OUT_DIR
"""
import glob
import json
import os
import sys
import time

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from mcap_ros2.reader import read_ros2_messages

TOPICS = ["/agentview/image", "/wrist/image", "/action", "/joint_states"]


def stamp(msg, log_time):
    h = getattr(msg, "header", None)
    return h.stamp.sec * 1_000_000_000 + h.stamp.nanosec if h is not None else log_time


def rgb(m):
    a = np.frombuffer(bytes(m.data), np.uint8).reshape(m.height, m.step)[:, : m.width * 3].reshape(m.height, m.width, 3)
    return a[:, :, ::-1] if m.encoding == "bgr8" else a


def ingest(path, out_dir):
    streams = {t: ([], []) for t in TOPICS}
    n_msgs = 0
    for m in read_ros2_messages(path, topics=TOPICS):
        n_msgs += 1
        t = m.channel.topic
        msg = m.ros_msg
        ts = stamp(msg, m.log_time_ns)
        if t in ("/agentview/image", "/wrist/image"):
            v = rgb(msg).tobytes()
        elif t == "/action":
            v = list(msg.data)
        else:
            v = list(msg.position)
        streams[t][0].append(ts)
        streams[t][1].append(v)
    clock = np.array(streams["/agentview/image"][0])
    period = np.median(np.diff(np.sort(clock)))
    cols = {"image": [], "wrist": [], "action": [], "joints": []}
    stamps = {topic: np.array(streams[topic][0]) for topic in TOPICS}
    for t in clock:
        row = {}
        for key, topic in [("image", "/agentview/image"), ("wrist", "/wrist/image"), ("action", "/action"), ("joints", "/joint_states")]:
            st = stamps[topic]
            i = np.searchsorted(st, t, side="right") - 1
            if i < 0 or t - st[i] > period:
                row = None
                break
            row[key] = streams[topic][1][i]
        if row:
            for k, v in row.items():
                cols[k].append(v)
    n = len(cols["image"])
    table = pa.table({
        "step": pa.array(np.arange(n, dtype=np.int64)),
        "action": pa.FixedSizeListArray.from_arrays(pa.array(np.array(cols["action"], dtype=np.float32).reshape(-1)), 7),
        "joint_states": pa.array(cols["joints"], type=pa.list_(pa.float64())),
        "agentview_rgb": pa.array(cols["image"], type=pa.binary()),
        "eye_in_hand_rgb": pa.array(cols["wrist"], type=pa.binary()),
    })
    pq.write_table(table, f"{out_dir}/{os.path.basename(path)}.parquet", compression="snappy", use_dictionary=False)
    return n_msgs


def main():
    src, out = sys.argv[1], sys.argv[2]
    os.makedirs(out, exist_ok=True)
    files = sorted(glob.glob(f"{src}/*.mcap"))
    t0 = time.perf_counter()
    msgs = sum(ingest(p, out) for p in files)
    dt = time.perf_counter() - t0
    mb = sum(os.path.getsize(p) for p in files) / 1e6
    print(json.dumps({"files": len(files), "messages": msgs, "mb": round(mb, 1), "seconds": round(dt, 3),
                      "msgs_per_s": round(msgs / dt), "mb_per_s": round(mb / dt, 1)}))


if __name__ == "__main__":
    main()
