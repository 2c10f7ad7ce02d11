# PAL TIAGo++ (tiago_dual): torso lift + two 7-DoF arms with Hey5 hands. The hand's index joint
# stands for the gripper (0 = open, 6.8 = closed).
name: tiago_dual
urdf: example-robot-data://tiago_description/robots/tiago_dual.urdf
joint_names: [torso_lift_joint,
              arm_left_1_joint, arm_left_2_joint, arm_left_3_joint, arm_left_4_joint,
              arm_left_5_joint, arm_left_6_joint, arm_left_7_joint,
              arm_right_1_joint, arm_right_2_joint, arm_right_3_joint, arm_right_4_joint,
              arm_right_5_joint, arm_right_6_joint, arm_right_7_joint,
              hand_left_index_joint, hand_right_index_joint]
arms:
  - name: left
    ee_link: hand_left_grasping_frame
    gripper: {joint: hand_left_index_joint, open: 0.0, closed: 6.8}
  - name: right
    ee_link: hand_right_grasping_frame
    gripper: {joint: hand_right_index_joint, open: 0.0, closed: 6.8}
