# Checkerboard with 9 x 6 inner corners (10 x 7 squares of 25 mm), as rendered by the simulator.
type: checkerboard
cols: 9
rows: 6
square_m: 0.025
