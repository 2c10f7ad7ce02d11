# Universal Robots UR5, 6 DoF, no gripper in the URDF (tool0 = flange).
name: ur5
urdf: example-robot-data://ur_description/urdf/ur5_robot.urdf
joint_names: [shoulder_pan_joint, shoulder_lift_joint, elbow_joint, wrist_1_joint, wrist_2_joint,
              wrist_3_joint]
arms:
  - name: arm
    ee_link: tool0
