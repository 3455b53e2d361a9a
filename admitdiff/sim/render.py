"""Headless camera rendering at the policy rate (10 Hz), uint8 (C, H, W).

Fast by construction: shadows are off in the scene, and the cameras show only geom groups 0 (task
objects, table, F/T body) and 3 (the arm's collision capsules) plus the LEAP collision boxes and tips
(group 0 in the hand file); the visual meshes (groups 1 and 2) are hidden. On a CPU llvmpipe renderer,
full meshes with shadows render about 20x slower.

Backend: ``MUJOCO_GL=egl`` (default set here if unset) works with Mesa's EGL; ``osmesa`` needs
Debian's libosmesa6.
"""

from __future__ import annotations



import atexit
import weakref

import mujoco
import numpy as np

from admitdiff.sim.scene import CAMERA_GEOM_GROUPS, camera_name


class Cameras:
    """Renders the named cameras of one model to uint8 (C, H, W) arrays."""

    def __init__(self, model: mujoco.MjModel, cameras: tuple[str, ...], size: int = 96, fast: bool = True):
        self.cameras = tuple(cameras)
        self.ids = {}
        for c in self.cameras:
            name = camera_name(c)  # raises on an unknown camera, naming the choices
            cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
            if cid < 0:
                raise ValueError(f"camera {c!r} ({name}) is not in this model")
            self.ids[c] = cid
        self.size = int(size)
        self._renderer = mujoco.Renderer(model, self.size, self.size) if self.cameras else None
        # free the GL context before interpreter teardown (EGL __del__ at exit otherwise prints errors)
        ref = weakref.ref(self)
        atexit.register(lambda: ref() is not None and ref().close())
        self.option = mujoco.MjvOption()
        if fast:
            self.option.geomgroup[:] = CAMERA_GEOM_GROUPS

    def render(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        """{camera: uint8 (3, H, W)}."""
        out = {}
        for c, cid in self.ids.items():
            self._renderer.update_scene(data, camera=cid, scene_option=self.option)
            out[c] = np.ascontiguousarray(self._renderer.render().transpose(2, 0, 1))  # (H, W, 3) -> (3, H, W)
        return out

    def close(self) -> None:
        if self._renderer is not None:
            try:
                self._renderer.close()
            except Exception:  # noqa: BLE001 - EGL teardown at interpreter exit can fail harmlessly
                pass
            self._renderer = None
