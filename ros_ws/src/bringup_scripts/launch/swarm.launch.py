"""A swarm on a Jazzy install: ``ros2 launch bringup_scripts swarm.launch.py topology:=triangle.yaml``.

Generic: what it starts is read at launch time from the plan ``swarm run`` starts (every node
with its namespace, parameters and remappings, the simulation clock, the recorder), by
``bringup_scripts.bringup.launch``; its arguments are ``ros2 launch bringup_scripts
swarm.launch.py --show-args``. docs/launch.md.
"""
from bringup_scripts.bringup.launch import launch_description


def generate_launch_description():
    return launch_description()
