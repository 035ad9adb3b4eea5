"""A tiny worker that speaks raidsim_protocol over a point-mass task, for the fast
tests of the bridge (timeouts, crashes, malformed frames). It never stands in for
LIBERO: it has one task, a mass that moves by the action's first two dims, and a
goal it succeeds at within 2 cm. Stdlib only.

Faults (`RAIDSIM_WORKER_FAULT`): `crash_at_step:N`, `hang_at_step:N`,
`bad_frame_at_step:N` (a frame of the wrong size), `garbage_at_step:N` (bytes that
are not a message), `raise_at_step:N` (a Python exception, replied as an
`internal` refusal the way the LIBERO worker replies one).
"""

import os
import sys
import time
import traceback

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import raidsim_protocol as proto  # noqa: E402

PROTO_IN, PROTO_OUT = proto.take_stdio()
FAULT, _, FAULT_STEP = os.environ.get("RAIDSIM_WORKER_FAULT", "").partition(":")
INIT_STATES = [(0.1 * i, -0.05 * i) for i in range(5)]
BDDL = "(define (problem pointmass) (:goal (And (On mass_1 goal_1))))"


class PointMass:
    def __init__(self):
        self.pos = None
        self.steps = 0
        self.cameras, self.size = [], 8

    def observation(self, bad_frame=False):
        x, y = self.pos
        objects = {"mass_1": [x, y, 0.0, 0.0, 0.0, 0.0, 1.0], "goal_1": [0.3, 0.2, 0.0, 0.0, 0.0, 0.0, 1.0]}
        state = {
            "joint_pos": [x, y, 0.0, 0.0, 0.0, 0.0, 0.0],
            "eef_pos": [x, y, 0.0],
            "eef_quat": [1.0, 0.0, 0.0, 0.0],
            "gripper_qpos": [0.04, -0.04],
        }
        blobs = []
        for cam in self.cameras:
            n = self.size - 1 if bad_frame else self.size
            shade = int(max(0, min(255, 128 + 400 * x)))
            blobs.append(proto.Blob(cam, "u8", [self.size, self.size, 3], bytes([shade]) * (n * n * 3)))
        success = abs(x - 0.3) < 0.02 and abs(y - 0.2) < 0.02
        reply = {"ok": True, "state": state, "objects": objects, "step": self.steps, "success": success, "done": success}
        reply["reward"] = 1.0 if success else 0.0
        return reply, blobs

    def handle(self, req):
        op = req.get("op")
        if op == "hello":
            return {"ok": True, "protocol": proto.PROTOCOL, "worker": "pointmass", "versions": {"python": sys.version.split()[0]}}, []
        if op == "reset":
            if req.get("suite") != "pointmass" or int(req.get("task", -1)) != 0:
                return proto.error("unknown_task", f"unknown task {req.get('suite')}/{req.get('task')}: pointmass has task 0"), []
            i = int(req["init_state"])
            if not 0 <= i < len(INIT_STATES):
                return proto.error("init_state_out_of_range", f"init state {i} out of range: task has {len(INIT_STATES)} (0-{len(INIT_STATES) - 1})"), []
            self.pos, self.steps = INIT_STATES[i], 0
            self.cameras, self.size = list(req.get("cameras", [])), int(req.get("size", 8))
            reply, blobs = self.observation()
            extents = {"mass_1": [-0.01, -0.01, 0.0, 0.01, 0.01, 0.02], "goal_1": [-0.05, -0.05, 0.0, 0.05, 0.05, 0.01]}
            reply.update(task_name="pointmass", language="move the mass to the goal", bddl=BDDL, init_states=len(INIT_STATES), extents=extents)
            return reply, blobs
        if op == "step":
            if self.pos is None:
                return proto.error("bad_request", "step before reset"), []
            a = req["action"]
            self.steps += 1
            fault_now = FAULT and int(FAULT_STEP or 0) == self.steps
            if fault_now and FAULT == "crash_at_step":
                os._exit(3)
            if fault_now and FAULT == "hang_at_step":
                time.sleep(3600)
            if fault_now and FAULT == "raise_at_step":
                raise RuntimeError(f"raise_at_step:{self.steps}")
            if fault_now and FAULT == "garbage_at_step":
                PROTO_OUT.write(b"\xff\xff\xff\x7fnot a message")
                PROTO_OUT.flush()
                time.sleep(3600)
            self.pos = (self.pos[0] + 0.05 * max(-1.0, min(1.0, a[0])), self.pos[1] + 0.05 * max(-1.0, min(1.0, a[1])))
            return self.observation(bad_frame=bool(fault_now and FAULT == "bad_frame_at_step"))
        return proto.error("bad_request", f"unknown op `{op}`"), []


def main():
    sim = PointMass()
    while True:
        msg = proto.read_message(PROTO_IN)
        if msg is None:
            return
        req, _ = msg
        if req.get("op") == "close":
            proto.write_message(PROTO_OUT, {"ok": True})
            return
        try:
            reply, blobs = sim.handle(req)
        except Exception as e:  # noqa: BLE001 - as libero_worker.py: a refusal
            traceback.print_exc(file=sys.stderr)
            reply, blobs = proto.error("internal", f"{type(e).__name__}: {e}"), []
        proto.write_message(PROTO_OUT, reply, blobs)


if __name__ == "__main__":
    main()
