# SO-101 (LeRobot), 5 DoF + jaw. The URDF lists joints from the gripper down; the policy order
# below is base to tip, as LeRobot sends it.
name: so101
urdf: example-robot-data://so_arm_description/urdf/so101.urdf
joint_names: [shoulder_pan, shoulder_lift, elbow_flex, wrist_flex, wrist_roll, gripper]
# ready pose: jaw closed, tool pointing (10 degrees off) down at (0.21, 0, 0.11) above the workspace
home: [0.0, -0.3, 0.1, 1.6, 0.0, 0.0]
arms:
  - name: arm
    ee_link: gripper_frame_link
    gripper: {joint: gripper, open: 1.74533, closed: 0.0}
# LeRobot's SO-101 follower (so_follower.py, use_degrees=True): arm joints in degrees about the
# middle of the calibrated range (MotorNormMode.DEGREES), the gripper 0..100 over its range of
# motion (MotorNormMode.RANGE_0_100), here the URDF's gripper limits.
lerobot:
  state:
    - {joint: shoulder_pan, name: shoulder_pan.pos, unit: deg}
    - {joint: shoulder_lift, name: shoulder_lift.pos, unit: deg}
    - {joint: elbow_flex, name: elbow_flex.pos, unit: deg}
    - {joint: wrist_flex, name: wrist_flex.pos, unit: deg}
    - {joint: wrist_roll, name: wrist_roll.pos, unit: deg}
    - {joint: gripper, name: gripper.pos, unit: percent, range: [-0.174533, 1.74533]}
# Where the SO-101 works in the tabletop simulator (geoprop_fk.sim.scene.TabletopLayout): with its
# tool pointing down it reaches ~0.12-0.30 m from the base at table height (less higher up), and
# its wrist cannot roll the jaw to the Panda's tool-down yaw (it holds 180 degrees); its closed
# moving jaw reaches past the fixed jaw's tip and lands on the button housing: it presses open.
tabletop:
  workspace_x: [0.16, 0.28]
  workspace_y: [-0.12, 0.12]
  hover_height: 0.05
  press_open: true
  push_height: 0.008  # the jaw tip rides over the puck at the Panda's 0.015
  down_yaw_deg: 180.0
  cameras:  # the Panda's framing (front: facing the robot across the table; side: from its right)
    front: {eye: [0.66, 0.0, 0.46], target: [0.2, 0.0, 0.05], fovy_deg: 55.0}
    side: {eye: [0.26, -0.48, 0.36], target: [0.21, 0.0, 0.06], fovy_deg: 60.0}
  # TabletopEnv(wrist_camera=True): fixed to gripper_link (the tool points along its -z), 5 cm
  # beside the jaw's axis and 1 cm behind its origin, looking along the jaw at a point 25 cm ahead
  wrist_camera: {link: gripper_link, eye: [0.05, 0.0, 0.01], target: [0.0, 0.0, -0.25], up: [1.0, 0.0, 0.0], fovy_deg: 70.0}
