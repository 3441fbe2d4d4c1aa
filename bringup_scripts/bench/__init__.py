"""The bench room: measured figures, printed and not asserted. ``swarm bench`` (the observer
study and the batch core, lockstep speed, the graph's scale, recorder throughput) and the
robustness studies (``python -m bringup_scripts.bench.robustness``). It imports every room
below the CLI and the pytest plugin (``bringup_scripts.testing``), and floors 1-3."""
