"""Write a ROS 2 MCAP log from one LIBERO demo with the official writers
(`mcap` + `mcap-ros2-support`), as a robot would have logged it: an upright camera
image topic, a wrist camera (bgr8), joint states and a 7-D action topic, each on its
own slightly jittered clock. Options produce the bad inputs the tests need.

Usage: libero_to_mcap.py HDF5 DEMO OUT.mcap [--jpeg] [--pad N] [--no-compression]
       [--action-dims K] [--short-image-at I] [--corrupt-jpeg-at I] [--protobuf-action]
       [--repeat R]
--repeat R logs the demo R times over, one continuous recording (a long log).
"""
import argparse
import io

import h5py
import numpy as np
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer

TIME = "int32 sec\nuint32 nanosec\n"
HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
SEP = "=" * 80 + "\n"


def msgdef(body, *deps):
    text = body
    for name, dep in deps:
        text += SEP + f"MSG: {name}\n" + dep
    return text


IMAGE = msgdef("std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n",
               ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME))
COMPRESSED = msgdef("std_msgs/Header header\nstring format\nuint8[] data\n",
                    ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME))
JOINTS = msgdef("std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
                ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME))
F64ARRAY = msgdef("std_msgs/MultiArrayLayout layout\nfloat64[] data\n",
                  ("std_msgs/MultiArrayLayout", "std_msgs/MultiArrayDimension[] dim\nuint32 data_offset\n"),
                  ("std_msgs/MultiArrayDimension", "string label\nuint32 size\nuint32 stride\n"))


def stamp(ns):
    return {"sec": int(ns // 1_000_000_000), "nanosec": int(ns % 1_000_000_000)}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("hdf5")
    p.add_argument("demo")
    p.add_argument("out")
    p.add_argument("--jpeg", action="store_true")
    p.add_argument("--pad", type=int, default=0)
    p.add_argument("--no-compression", action="store_true")
    p.add_argument("--action-dims", type=int, default=7)
    p.add_argument("--short-image-at", type=int, default=-1)
    p.add_argument("--corrupt-jpeg-at", type=int, default=-1)
    p.add_argument("--protobuf-action", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeat", type=int, default=1)
    a = p.parse_args()

    g = h5py.File(a.hdf5, "r")["data"][a.demo]
    actions = np.tile(g["actions"][:], (a.repeat, 1))
    # LIBERO stores frames bottom-up; cameras publish upright.
    agent = np.tile(g["obs/agentview_rgb"][:][:, ::-1], (a.repeat, 1, 1, 1))
    wrist = np.tile(g["obs/eye_in_hand_rgb"][:][:, ::-1], (a.repeat, 1, 1, 1))
    joints = np.tile(g["obs/joint_states"][:], (a.repeat, 1))
    rng = np.random.default_rng(a.seed)
    t0 = 1_700_000_000_000_000_000
    dt = 50_000_000  # 20 Hz

    with open(a.out, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE if a.no_compression else CompressionType.ZSTD)
        s_img = w.register_msgdef("sensor_msgs/msg/CompressedImage" if a.jpeg else "sensor_msgs/msg/Image",
                                  COMPRESSED if a.jpeg else IMAGE)
        s_raw = w.register_msgdef("sensor_msgs/msg/Image", IMAGE)
        s_js = w.register_msgdef("sensor_msgs/msg/JointState", JOINTS)
        s_act = w.register_msgdef("std_msgs/msg/Float64MultiArray", F64ARRAY)
        if a.protobuf_action:
            # A mapped topic whose schema this reader does not know.
            sid = w._writer.register_schema(name="raid.Action", encoding="protobuf", data=b"\x0a\x00")
            cid = w._writer.register_channel(topic="/action", message_encoding="protobuf", schema_id=sid)
        for k in range(len(actions)):
            base = t0 + k * dt
            # The command goes out first, the frames it produced are stamped after it.
            t_act = base - 10_000_000 + int(rng.integers(-2_000_000, 2_000_000))
            t_img = base + int(rng.integers(0, 3_000_000))
            t_wr = base - int(rng.integers(0, 3_000_000))
            t_js = base - 5_000_000 + int(rng.integers(-2_000_000, 2_000_000))
            act = actions[k][: a.action_dims] if a.action_dims <= 7 else np.concatenate([actions[k], [0.0]])
            if a.protobuf_action:
                w._writer.add_message(channel_id=cid, log_time=t_act, publish_time=t_act, data=b"\x00", sequence=k)
            else:
                w.write_message("/action", s_act, {"layout": {"dim": [], "data_offset": 0}, "data": act.tolist()},
                                log_time=t_act, publish_time=t_act, sequence=k)
            w.write_message("/joint_states", s_js, {"header": {"stamp": stamp(t_js), "frame_id": "base"},
                                                    "name": [f"joint{i}" for i in range(joints.shape[1])],
                                                    "position": joints[k].tolist(), "velocity": [], "effort": []},
                            log_time=t_js + 1000, publish_time=t_js + 1000, sequence=k)
            hdr = {"stamp": stamp(t_img), "frame_id": "agentview"}
            if a.jpeg:
                from PIL import Image
                buf = io.BytesIO()
                Image.fromarray(np.ascontiguousarray(agent[k])).save(buf, format="JPEG", quality=95)
                data = buf.getvalue()
                if k == a.corrupt_jpeg_at:
                    data = data[:20] + bytes(len(data) - 20)
                w.write_message("/agentview/image", s_img, {"header": hdr, "format": "jpeg", "data": data},
                                log_time=t_img + 2000, publish_time=t_img + 2000, sequence=k)
            else:
                h, wd, _ = agent[k].shape
                step = wd * 3 + a.pad
                rows = np.zeros((h, step), dtype=np.uint8)
                rows[:, : wd * 3] = agent[k].reshape(h, wd * 3)
                data = rows.tobytes()
                if k == a.short_image_at:
                    data = data[:-7]
                w.write_message("/agentview/image", s_img, {"header": hdr, "height": h, "width": wd, "encoding": "rgb8",
                                                             "is_bigendian": 0, "step": step, "data": data},
                                log_time=t_img + 2000, publish_time=t_img + 2000, sequence=k)
            bgr = np.ascontiguousarray(wrist[k][:, :, ::-1])
            w.write_message("/wrist/image", s_raw, {"header": {"stamp": stamp(t_wr), "frame_id": "wrist"},
                                                     "height": bgr.shape[0], "width": bgr.shape[1], "encoding": "bgr8",
                                                     "is_bigendian": 0, "step": bgr.shape[1] * 3, "data": bgr.tobytes()},
                            log_time=t_wr + 2000, publish_time=t_wr + 2000, sequence=k)
        w.finish()


if __name__ == "__main__":
    main()
