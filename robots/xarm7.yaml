# UFACTORY xArm7, 7 DoF, no gripper in the URDF.
name: xarm7
urdf: example-robot-data://xarm_description/urdf/xarm7.urdf
joint_names: [joint1, joint2, joint3, joint4, joint5, joint6, joint7]
arms:
  - name: arm
    ee_link: link_eef
