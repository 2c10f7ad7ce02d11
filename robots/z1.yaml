# Unitree Z1, 6 DoF + one-jaw gripper (jointGripper: -1.5707 open, 0 closed).
name: z1
urdf: example-robot-data://z1_description/urdf/z1.urdf
joint_names: [joint1, joint2, joint3, joint4, joint5, joint6, jointGripper]
arms:
  - name: arm
    ee_link: gripperStator
    gripper: {joint: jointGripper, open: -1.5707, closed: 0.0}
