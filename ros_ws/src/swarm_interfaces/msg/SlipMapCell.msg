# One cell of a slip map (swarm_interfaces/SlipMap): what a robot knows of the ground there.

uint32 index           # iy * columns + ix in the map's grid
float64 x              # [m] the cell's centre
float64 y              # [m]
# per wheel side: the slip mu (ground travel = wheel travel / mu), its variance when it was
# measured (inf: this side is not known), and the time it was measured [s] on the swarm's clock
# (a saved map's cells are measured before t = 0)
float64 slip_left
float64 slip_right
float64 variance_left
float64 variance_right
float64 measured_left_s
float64 measured_right_s
