"""The run as Foxglove shows it: the robot's pose, the map, people, cups and decisions (``{ns}/viz/...``)."""
