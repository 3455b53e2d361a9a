"""A small stiff plate under the palm and the EE height at which the hand first touches it (tests that press)."""

import mujoco

from admitdiff.sim.scene import HOME_EE_POS, HOME_EE_QUAT


def plate_extra(name: str, top_z: float):
    """A scene extra: a 3 x 3 cm plate (top at ``top_z`` m) under the palm's centre, narrower than the palm so
    that only the palm meets it."""

    def add(spec):
        body = spec.worldbody.add_body(name=name, pos=[HOME_EE_POS[0] - 0.03, HOME_EE_POS[1] - 0.02, top_z - 0.01])
        body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.015, 0.015, 0.01], solref=[0.004, 1.0],
                      rgba=[0.3, 0.3, 0.8, 1])

    return add


def lower_until_contact(sim, geom: str) -> tuple[int, list]:
    """Lower the EE target 1 mm at a time from home until the hand touches ``geom``; its id and the contacts."""
    m, d, r = sim.model, sim.data, sim.robot
    gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, geom)
    target = HOME_EE_POS.copy()
    while True:
        target[2] -= 0.001
        r.set_ee_target(target, HOME_EE_QUAT)
        sim.step(10)
        touching = [c for c in d.contact[: d.ncon] if gid in (c.geom1, c.geom2)]
        if touching:
            return gid, touching
        assert target[2] > 0.05, "the hand never reached the plate"
