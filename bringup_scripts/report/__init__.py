"""The report room: what a recorded run says. ``swarm report``'s metrics from a bag, the paper's
figures, ``swarm tables`` and ``swarm golden`` (fresh runs against the golden bags). It imports
the bags and bringup rooms and floors 1-3."""
