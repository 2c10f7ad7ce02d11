# SO-101 (LeRobot), 5 DoF + jaw. The URDF lists joints from the gripper down; the policy order
# below is base to tip, as LeRobot sends it.
name: so101
urdf: example-robot-data://so_arm_description/urdf/so101.urdf
joint_names: [shoulder_pan, shoulder_lift, elbow_flex, wrist_flex, wrist_roll, gripper]
arms:
  - name: arm
    ee_link: gripper_frame_link
    gripper: {joint: gripper, open: 1.74533, closed: 0.0}
