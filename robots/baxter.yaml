# Rethink Baxter, two 7-DoF arms with parallel grippers (the r_finger joints mimic l_finger).
name: baxter
urdf: example-robot-data://baxter_description/urdf/baxter.urdf
joint_names: [left_s0, left_s1, left_e0, left_e1, left_w0, left_w1, left_w2,
              right_s0, right_s1, right_e0, right_e1, right_w0, right_w1, right_w2,
              l_gripper_l_finger_joint, r_gripper_l_finger_joint]
arms:
  - name: left
    ee_link: left_gripper
    gripper: {joint: l_gripper_l_finger_joint, open: 0.020833, closed: 0.0}
  - name: right
    ee_link: right_gripper
    gripper: {joint: r_gripper_l_finger_joint, open: 0.020833, closed: 0.0}
