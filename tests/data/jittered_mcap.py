"""Write a ROS 2 MCAP log with the official writer (`mcap-ros2-support`) whose
topics are stamped around one 20 Hz clock, each off by 1-3 ms either way, as real
logs are: an image, joint states and a 7-D action per tick, all carrying the tick
index k (action[0] = k, position[0] = k, every pixel = k % 256).

Also writes OUT.json with the stamps of each topic, so a test can work out what a
matching rule must pick.

Usage: jittered_mcap.py OUT.mcap [--steps N] [--seed S]
"""
import argparse
import json

import numpy as np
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
JOINTS = msgdef("std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
                ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME))
F64ARRAY = msgdef("std_msgs/MultiArrayLayout layout\nfloat64[] data\n",
                  ("std_msgs/MultiArrayLayout", "std_msgs/MultiArrayDimension[] dim\nuint32 data_offset\n"),
                  ("std_msgs/MultiArrayDimension", "string label\nuint32 size\nuint32 stride\n"))


def stamp(ns):
    return {"sec": int(ns // 1_000_000_000), "nanosec": int(ns % 1_000_000_000)}


def jitter(rng):
    """1-3 ms, either side of the tick."""
    return int(rng.choice([-1, 1]) * rng.integers(1_000_000, 3_000_001))


def main():
    p = argparse.ArgumentParser()
    p.add_argument("out")
    p.add_argument("--steps", type=int, default=164)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()

    rng = np.random.default_rng(a.seed)
    t0 = 1_700_000_000_000_000_000
    dt = 50_000_000  # 20 Hz
    side = 8
    stamps = {"image": [], "joints": [], "action": []}
    with open(a.out, "wb") as f:
        w = Writer(f)
        s_img = w.register_msgdef("sensor_msgs/msg/Image", IMAGE)
        s_js = w.register_msgdef("sensor_msgs/msg/JointState", JOINTS)
        s_act = w.register_msgdef("std_msgs/msg/Float64MultiArray", F64ARRAY)
        for k in range(a.steps):
            base = t0 + k * dt
            t_img, t_js, t_act = base + jitter(rng), base + jitter(rng), base + jitter(rng)
            stamps["image"].append(t_img)
            stamps["joints"].append(t_js)
            stamps["action"].append(t_act)
            act = [float(k), 0.1, -0.2, 0.3, 0.0, 0.0, 1.0 if k % 2 else -1.0]
            # Float64MultiArray has no header: its log time is its stamp.
            w.write_message("/action", s_act, {"layout": {"dim": [], "data_offset": 0}, "data": act},
                            log_time=t_act, publish_time=t_act, sequence=k)
            w.write_message("/joint_states", s_js, {"header": {"stamp": stamp(t_js), "frame_id": "base"},
                                                    "name": [f"joint{i}" for i in range(7)],
                                                    "position": [float(k)] + [0.5] * 6, "velocity": [], "effort": []},
                            log_time=t_js + 1000, publish_time=t_js + 1000, sequence=k)
            pixels = np.full((side, side * 3), k % 256, dtype=np.uint8)
            w.write_message("/camera/image", s_img, {"header": {"stamp": stamp(t_img), "frame_id": "camera"},
                                                     "height": side, "width": side, "encoding": "rgb8",
                                                     "is_bigendian": 0, "step": side * 3, "data": pixels.tobytes()},
                            log_time=t_img + 2000, publish_time=t_img + 2000, sequence=k)
        w.finish()
    with open(a.out + ".json", "w") as f:
        json.dump(stamps, f)


if __name__ == "__main__":
    main()
