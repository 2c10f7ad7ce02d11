# Franka Emika Panda, 7 DoF + parallel gripper (finger_joint2 mimics finger_joint1).
name: panda
urdf: example-robot-data://panda_description/urdf/panda.urdf
joint_names: [panda_joint1, panda_joint2, panda_joint3, panda_joint4, panda_joint5, panda_joint6,
              panda_joint7, panda_finger_joint1]
home: [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785, 0.04]   # optional: a ready pose, joint_names order
base_pose: {position: [0.0, 0.0, 0.0], quat_wxyz: [1.0, 0.0, 0.0, 0.0]}
arms:
  - name: arm
    ee_link: panda_hand_tcp
    gripper: {joint: panda_finger_joint1, open: 0.04, closed: 0.0}
# The tabletop is the Panda's by default (geoprop_fk.sim.scene.TabletopLayout); only the ArUco
# marker a scene built with marker=True carries is set here: 5 cm (DICT_4X4_50 id 0) on a plate
# in front of the hand, facing along the TCP's x axis (the front camera in the tool-down pose);
# marker x = -TCP y, marker y = -TCP z (up when the tool points down).
# The wrist camera (TabletopEnv(wrist_camera=True)): fixed to panda_hand, 6 cm beside its axis and
# 2 cm along it, looking along the gripper at a point 30 cm ahead (eye/target/up in the hand's frame).
tabletop:
  marker: {size_m: 0.05, position: [0.045, 0.0, -0.075], quat_wxyz: [0.5, -0.5, 0.5, -0.5], dictionary: DICT_4X4_50, id: 0}
  wrist_camera: {link: panda_hand, eye: [0.06, 0.0, 0.02], target: [0.0, 0.0, 0.3], up: [1.0, 0.0, 0.0], fovy_deg: 70.0}
