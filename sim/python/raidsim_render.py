"""Render modes of raidstore's LIBERO worker, and the timing of a step's frames.

`faithful` is LIBERO's defaults: a 640x480 offscreen buffer with 4x MSAA,
reflections and the skybox, every observation rendered. These are the frames of
the official LIBERO datasets.

`fast` changes only how frames are drawn, never the physics (no control rate,
substep or state is touched). Each change below was measured on its own
(benches/render_modes.py) and is kept because it pays:
  - no MSAA (`vis.quality.offsamples = 0`): `mjr_readPixels` stops resolving the
    multisampled buffer;
  - no reflections;
  - lower-polygon copies of the heaviest visual meshes (over MAX_FACES faces:
    the bowls, the pedestal, the arm's links), made by vertex clustering. Only
    meshes that no colliding geom uses are touched, and only their faces, which
    MuJoCo reads for drawing alone (the physics of a non-colliding geom was fixed
    when the model was compiled);
  - no frames drawn that nothing reads: the reset and the settle steps ask for
    none, so the camera sensor returns a blank frame without drawing.
Measured and not kept (no gain): an offscreen buffer the size of the frame
instead of 640x480 (`buffer`), and no skybox (`skybox`: none is in view).
The render context keeps its `vopt` and `scn` (geom groups and flags): only the
MuJoCo GPU context (`MjrContext`) is rebuilt after the quality change, so no
collision geometry appears in the frames.
"""

import time

import mujoco
import numpy as np

MODES = ("fast", "faithful")
# A visual mesh with more faces than this is drawn from a vertex-clustered copy.
MAX_FACES = 3000
FAST = ("msaa", "reflection", "lowpoly")


class FrameClock:
    """Wraps each camera observable's sensor: it times every draw, and while
    `skip` is set it returns a blank frame without drawing (the frames of a
    reset or a settle step, which nothing reads). The observable's sampling
    clock runs as before, so the frame after a step is drawn at the same
    substep in every mode."""

    def __init__(self, env, cameras):
        self.skip = False
        self.render_s = 0.0
        inner = env.env
        for cam in cameras:
            obs = inner._observables.get(cam + "_image")
            if obs is not None:
                obs._sensor = self._wrap(obs._sensor)

    def _wrap(self, sensor):
        blank = {}

        def timed(obs_cache):
            if self.skip:
                if "frame" not in blank:
                    blank["frame"] = np.zeros_like(sensor(obs_cache))
                return blank["frame"]
            t = time.perf_counter()
            out = sensor(obs_cache)
            self.render_s += time.perf_counter() - t
            return out

        timed.__modality__ = getattr(sensor, "__modality__", "image")
        timed.__name__ = getattr(sensor, "__name__", "camera_rgb")
        return timed

    def take(self):
        """Seconds spent drawing since the last call."""
        s, self.render_s = self.render_s, 0.0
        return s


def apply(env, mode, size, changes=None):
    """Puts the environment's renderer in `mode`. `changes` (a set of names) picks
    subset of the candidate changes for measurement: `msaa`, `buffer`,
    `reflection`, `skybox`, `lowpoly`; None applies fast mode's (FAST)."""
    if mode == "faithful":
        return
    if mode != "fast":
        raise ValueError(f"unknown render mode `{mode}` (known: {', '.join(MODES)})")
    changes = set(FAST) if changes is None else set(changes)
    sim = env.env.sim
    ctx = sim._render_context_offscreen
    if ctx is None:
        return
    model = sim.model._model
    if "msaa" in changes:
        model.vis.quality.offsamples = 0
    if "buffer" in changes:
        model.vis.global_.offwidth = size
        model.vis.global_.offheight = size
    if "lowpoly" in changes:
        for mesh in visual_only_meshes(model):
            if model.mesh_facenum[mesh] > MAX_FACES:
                decimate(model, mesh, MAX_FACES)
    if changes & {"msaa", "buffer", "lowpoly"}:
        ctx.gl_ctx.make_current()
        ctx.con.free()
        ctx._set_mujoco_context_and_buffers()
    if "reflection" in changes:
        ctx.scn.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    if "skybox" in changes:
        ctx.scn.flags[mujoco.mjtRndFlag.mjRND_SKYBOX] = 0


def visual_only_meshes(model):
    """Meshes every user of which is a geom that collides with nothing."""
    users = {}
    for g in range(model.ngeom):
        if model.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            users.setdefault(int(model.geom_dataid[g]), []).append(g)
    return [
        mesh
        for mesh, geoms in sorted(users.items())
        if all(model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0 for g in geoms)
    ]


def decimate(model, mesh, max_faces):
    """Replaces the faces of `mesh` by a vertex-clustered subset of at most
    `max_faces`: vertices in one cell of a grid over the mesh's box become the
    cell's first vertex, and faces that collapse or repeat are dropped. The face
    array keeps its length (MuJoCo's layout is fixed); the mesh's face count
    shrinks, so the renderer uploads only the kept faces."""
    adr, n = int(model.mesh_faceadr[mesh]), int(model.mesh_facenum[mesh])
    vadr, nv = int(model.mesh_vertadr[mesh]), int(model.mesh_vertnum[mesh])
    faces = np.array(model.mesh_face[adr : adr + n])
    verts = np.array(model.mesh_vert[vadr : vadr + nv], dtype=np.float64)
    lo, extent = verts.min(axis=0), np.ptp(verts, axis=0).max()
    cells = 64
    while True:
        keys = np.floor((verts - lo) / (extent / cells + 1e-12)).astype(np.int64)
        _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
        mapped = first[inverse.ravel()][faces]
        ok = (mapped[:, 0] != mapped[:, 1]) & (mapped[:, 1] != mapped[:, 2]) & (mapped[:, 0] != mapped[:, 2])
        idx = np.nonzero(ok)[0]
        _, unique = np.unique(np.sort(mapped[idx], axis=1), axis=0, return_index=True)
        keep = idx[np.sort(unique)]
        if len(keep) <= max_faces or cells <= 4:
            break
        cells //= 2
    k = len(keep)
    model.mesh_face[adr : adr + k] = mapped[keep]
    model.mesh_facenormal[adr : adr + k] = np.array(model.mesh_facenormal[adr : adr + n])[keep]
    if model.mesh_texcoordnum[mesh] > 0:
        model.mesh_facetexcoord[adr : adr + k] = np.array(model.mesh_facetexcoord[adr : adr + n])[keep]
    model.mesh_facenum[mesh] = k
