"""Operating the graph as a ROS system: separate processes, supervision, colcon builds."""
