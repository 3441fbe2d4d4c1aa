# A robot's slip map (/<robot>/slip_map, docs/slip_map.md): what it knows of the ground's slip
# on a grid of square cells, its own measurements merged with its in-neighbours' maps. Published
# a few times a second; a robot merges the maps of the robots it hears (the topology's edges).

# stamp: when it was published; frame_id: the frame of the grid (the swarm's world frame)
std_msgs/Header header

# the grid: cells of cell_m [m], column ix covering x in [x_min + ix cell_m, x_min + (ix+1) cell_m),
# row iy likewise in y; a cell's index is iy * columns + ix
float64 cell_m
float64 x_min      # [m]
float64 y_min      # [m]
uint32 columns
uint32 rows

# the cells known, in increasing index (a cell is listed when either wheel side knows it)
SlipMapCell[] cells
