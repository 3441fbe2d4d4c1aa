"""The bringup room: a swarm from its topology file to its processes. The topology parser and
``swarm check``, the plan of nodes, the supervisor of ``swarm run`` (clock, recorder, host
processes, lockstep barrier, handshake between bringups), the host process, external drivers,
formation switches and the Foxglove live view. It imports the bags room (the run's writer and
recorder) and floors 1-3."""
