"""A scene's other bodies stay in the MuJoCo plant's world (issue #22): left out of the arm, there to be touched.

``from_mjcf`` leaves a free object out of the arm (``Arm.left_out``); the
MuJoCo plant keeps it in its world, at rest at the file's pose, moved only by
MuJoCo (gravity, the floor, the arm). Out of reach it changes nothing: the
arm's run is bit for bit the run without it. In the arm's way the arm
touches it: the box is pushed and the arm is held back.
"""

import numpy as np
import pytest

import phrikit as pk
from phrikit.digital import DigitalLoop, MujocoPlant
from phrikit.errors import ParameterError

#: A two-hinge arm swinging in the x-y plane 5 cm above a floor (hinges about z, so gravity does not load it),
#: capsule links that collide, and a free box resting on the floor, placed by ``{box}``.
SCENE = """<mujoco model="scene">
  <compiler angle="radian"/>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1"/>
    <body name="l1" pos="0 0 0.05">
      <joint name="j1" type="hinge" axis="0 0 1"/>
      <geom type="capsule" fromto="0 0 0 0.4 0 0" size="0.02" mass="1.0"/>
      <body name="l2" pos="0.4 0 0">
        <joint name="j2" type="hinge" axis="0 0 1"/>
        <geom type="capsule" fromto="0 0 0 0.3 0 0" size="0.02" mass="0.5"/>
        <site name="tool" pos="0.3 0 0"/>
      </body>
    </body>
    {box}
  </worldbody>
</mujoco>"""
BOX = '<body name="box" pos="{x} {y} 0.04"><freejoint/><geom type="box" size="0.04 0.04 0.04" mass="0.3"/></body>'
Q0 = np.array([0.0, 0.3])


def _run(tmp_path, name, box):
    path = tmp_path / f"{name}.xml"
    path.write_text(SCENE.format(box=box))
    arm = pk.from_mjcf(path, "tool")
    # PD to a posture that swings the arm by +0.6 rad at the shoulder (towards +y).
    law = pk.PDGravity(kp=[20.0, 10.0], kd=[4.0, 2.0], model=arm)
    run = pk.simulate(arm, law, pk.JointReference(pk.Constant(Q0 + np.array([0.6, 0.0]))), q0=Q0, t_final=0.6, dt=1e-3,
                      digital=DigitalLoop(period=1e-3), plant=MujocoPlant(), save_every=10)
    return arm, run


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("scene")
    alone = _run(tmp, "alone", "")[1]
    far_arm, far = _run(tmp, "far", BOX.format(x=-1.0, y=-1.0))
    near = _run(tmp, "near", BOX.format(x=0.55, y=0.32))[1]  # in the tip's swing, 0.65 m from the base
    return alone, far_arm, far, near


def test_a_free_object_is_left_out_of_the_arm_and_kept_in_the_world(runs):
    alone, far_arm, far, _ = runs
    assert far_arm.left_out == ("box",) and far_arm.n_joints == 2
    assert far.status == "completed" and far.info["plant"]["kind"] == "mujoco"
    # Out of reach, the box (which settles on the floor) does not touch the arm: the same run bit for bit.
    np.testing.assert_array_equal(far.q, alone.q)
    np.testing.assert_array_equal(far.tau, alone.tau)


def test_the_arm_touches_an_object_in_its_way(runs):
    alone, _, _, near = runs
    assert near.status == "completed"
    # Free, the shoulder reaches most of its 0.6 rad; pushing the box along the floor (its weight, the
    # floor's friction) holds it back by a few hundredths of a radian at 0.6 s (0.05 rad here).
    free_swing, blocked_swing = alone.q[-1, 0] - Q0[0], near.q[-1, 0] - Q0[0]
    assert free_swing > 0.4
    assert blocked_swing < free_swing - 0.02
    assert np.array_equal(near.q[:5], alone.q[:5])  # the same until the link reaches the box


def test_a_joint_on_the_arm_that_the_robot_does_not_control_is_refused(tmp_path):
    path = tmp_path / "three.xml"
    path.write_text(SCENE.format(box="").replace(
        '<site name="tool" pos="0.3 0 0"/>',
        '<body name="l3" pos="0.3 0 0"><joint name="j3" type="hinge" axis="0 0 1"/>'
        '<geom type="capsule" fromto="0 0 0 0.1 0 0" size="0.02" mass="0.2"/><site name="tool" pos="0.1 0 0"/></body>'))
    two = pk.from_mjcf(path, "tool", joints=["j1", "j2"], lock={"j3": 0.0})
    import mujoco

    compiled = mujoco.MjModel.from_xml_path(str(path))
    with pytest.raises(ParameterError) as err:
        MujocoPlant(compiled).build(two, 1e-3)
    assert err.value.field == "plant.model" and "'j3'" in str(err.value) and "\n" not in str(err.value)
