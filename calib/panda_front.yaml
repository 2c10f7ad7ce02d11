%YAML 1.2
---
camera_name: panda_front
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 610., 0., 319.5, 0., 610., 239.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ 0., 0., 0., 0., 0. ]
T_cam_world: !!opencv-matrix
   rows: 4
   cols: 4
   dt: d
   data: [ 0., 1., 0., 0., 0.53399299138798184, 0., -0.84548890303097102,
       0.013349824784699378, -0.84548890303097102, 0.,
       -0.53399299138798184, 1.6642781564925428, 0., 0., 0., 1. ]
