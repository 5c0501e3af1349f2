<!--
  pusher_planar.xml: the pusher of pusher.xml for 2D soft bodies that live in the world x-z
  plane (y = 0). Everything moves in that plane: the finger has only world x and z slides, no
  joint moves anything out of the plane, and the finger tip is a capsule whose axis is along
  world y, so its section by the x-z plane is a disc of radius 8 mm (the 2D finger). softmj
  simulates the soft body itself; nothing soft is in this file.

  Geoms
    table       static box, top surface at z = 0; its x-z section is the segment z = 0,
                x in [-0.4, 0.4] (0.8 x 0.6 x 0.04 m slab)
    finger_tip  capsule, radius 8 mm, axis along world y from y = -0.05 to y = 0.05; the body
                origin is on the axis, so the x-z section is the disc of radius 0.008 centred at
                (qpos(finger_x), qpos(finger_z))
  Bodies
    finger      0.25 kg (carriage + finger), gravity-compensated (gravcomp = 1)
  Joints (slide, world axes; qpos = world coordinate of the finger body origin, via ref)
    finger_x    along world x, range [-0.3, 0.3] m, qpos0 = 0
    finger_z    along world z, range [0, 0.3] m, qpos0 = 0.05 (disc 42 mm above the table)
  Actuators (position servos, ctrl = target world coordinate [m])
    act_x, act_z  kp = 4e4 N/m (0.5 mm steady error under a 20 N load), critically damped
                  (dampratio = 1, i.e. kv = 2 sqrt(kp m) = 200 N s/m), force limited to +-100 N
  Keyframe
    home        finger at (0, 0.05) with the servo targets equal to that pose: load it with
                mujoco.mj_resetDataKeyframe(model, data, 0); a plain reset leaves ctrl = 0.
  Contact filter (contype / conaffinity bits): bit 1 = static environment, bit 2 = fingers.
    table 1/2, finger_tip 2/1: the finger collides with the table only. The visual-only shaft
    geom has 0/0.
  Integrator implicitfast at 1 ms, so the servo damping is integrated implicitly.
-->
<mujoco model="pusher_planar">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81"/>

  <visual>
    <global offwidth="1280" offheight="960"/>
  </visual>

  <worldbody>
    <light name="top" pos="0 -1.0 1.0" dir="0 0.7 -0.7" directional="true"/>
    <geom name="table" type="box" size="0.4 0.3 0.02" pos="0 0 -0.02" rgba="0.6 0.5 0.4 1"
          contype="1" conaffinity="2" friction="0.5 0.005 0.0001"/>

    <body name="finger" pos="0 0 0.05" gravcomp="1">
      <inertial pos="0 0 0.03" mass="0.25" diaginertia="1.5e-4 1.5e-4 4e-5"/>
      <joint name="finger_x" type="slide" axis="1 0 0" range="-0.3 0.3"/>
      <joint name="finger_z" type="slide" axis="0 0 1" ref="0.05" range="0 0.3"/>
      <geom name="finger_tip" type="capsule" fromto="0 -0.05 0 0 0.05 0" size="0.008"
            contype="2" conaffinity="1" friction="0.5 0.005 0.0001" rgba="0.2 0.4 0.8 1"/>
      <geom name="finger_shaft" type="box" size="0.004 0.004 0.03" pos="0 0.05 0.03"
            contype="0" conaffinity="0" group="1" rgba="0.3 0.3 0.3 1"/>
    </body>
  </worldbody>

  <actuator>
    <position name="act_x" joint="finger_x" kp="4e4" dampratio="1" ctrlrange="-0.3 0.3"
              forcerange="-100 100"/>
    <position name="act_z" joint="finger_z" kp="4e4" dampratio="1" ctrlrange="0 0.3"
              forcerange="-100 100"/>
  </actuator>

  <keyframe>
    <key name="home" qpos="0 0.05" ctrl="0 0.05"/>
  </keyframe>
</mujoco>
