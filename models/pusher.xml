<!--
  pusher.xml: a table and a one-finger pusher for 3D soft bodies (softmj simulates the soft body
  itself; nothing soft is in this file).

  Geoms
    table       static box, top surface at z = 0 (0.8 x 0.6 x 0.04 m slab)
    finger_tip  capsule, radius 8 mm, axis along world z, 6 cm between its sphere centres; the
                body origin is the centre of its lower sphere, so the lowest point of the finger
                is at z = qpos(finger_z) - 0.008
  Bodies
    finger      0.25 kg (carriage + finger), gravity-compensated (gravcomp = 1)
  Joints (slide, world axes; qpos = world coordinate of the finger body origin, via ref)
    finger_x    along world x, range [-0.3, 0.3] m, qpos0 = 0
    finger_z    along world z, range [0, 0.3] m, qpos0 = 0.05 (tip 42 mm above the table)
  Actuators (position servos, ctrl = target world coordinate [m])
    act_x, act_z  kp = 4e4 N/m (0.5 mm steady error under a 20 N load), critically damped
                  (dampratio = 1, i.e. kv = 2 sqrt(kp m) = 200 N s/m), force limited to +-100 N
  Keyframe
    home        finger at (0, 0.05) with the servo targets equal to that pose: load it with
                mujoco.mj_resetDataKeyframe(model, data, 0); a plain reset leaves ctrl = 0, which
                drives the finger down onto the table.
  Contact filter (contype / conaffinity bits): bit 1 = static environment, bit 2 = fingers.
    table 1/2, finger_tip 2/1: the finger collides with the table only; fingers never collide
    with each other. The visual-only carriage geom has 0/0.
  Integrator implicitfast at 1 ms, so the servo damping is integrated implicitly.
-->
<mujoco model="pusher">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.001" integrator="implicitfast" gravity="0 0 -9.81"/>

  <visual>
    <global offwidth="1280" offheight="960"/>
  </visual>

  <worldbody>
    <light name="top" pos="0 0 1.5" dir="0 0 -1" directional="true"/>
    <geom name="table" type="box" size="0.4 0.3 0.02" pos="0 0 -0.02" rgba="0.6 0.5 0.4 1"
          contype="1" conaffinity="2" friction="0.5 0.005 0.0001"/>

    <body name="finger" pos="0 0 0.05" gravcomp="1">
      <inertial pos="0 0 0.04" mass="0.25" diaginertia="1.5e-4 1.5e-4 4e-5"/>
      <joint name="finger_x" type="slide" axis="1 0 0" range="-0.3 0.3"/>
      <joint name="finger_z" type="slide" axis="0 0 1" ref="0.05" range="0 0.3"/>
      <geom name="finger_tip" type="capsule" fromto="0 0 0 0 0 0.06" size="0.008"
            contype="2" conaffinity="1" friction="0.5 0.005 0.0001" rgba="0.2 0.4 0.8 1"/>
      <geom name="finger_carriage" type="box" size="0.015 0.015 0.01" pos="0 0 0.075"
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
