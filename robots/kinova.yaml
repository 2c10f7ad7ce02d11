# Kinova Jaco2 j2s6s200, 6 DoF (fingers are fixed joints in this URDF).
name: kinova
urdf: example-robot-data://kinova_description/robots/kinova.urdf
joint_names: [j2s6s200_joint_1, j2s6s200_joint_2, j2s6s200_joint_3, j2s6s200_joint_4,
              j2s6s200_joint_5, j2s6s200_joint_6]
arms:
  - name: arm
    ee_link: j2s6s200_end_effector
