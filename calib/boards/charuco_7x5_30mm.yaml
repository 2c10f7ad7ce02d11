# ChArUco board: 7 x 5 squares of 30 mm with 22 mm ArUco markers (DICT_4X4_50).
type: charuco
squares_x: 7
squares_y: 5
square_m: 0.03
marker_m: 0.022
dictionary: DICT_4X4_50
