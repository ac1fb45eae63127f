"""Bags: rosbag2/MCAP files of the graph's topics.

``writer`` (``BagWriter``, the direct engine's ``DirectBagWriter``), ``recorder_node`` (the
rclpy node that records the graph; the only module here that imports rclpy), ``mcap`` (the
fast MCAP index reader), ``files`` (bag discovery, the scenario in ``custom_data``),
``rosbags_compat`` (the one door to rosbags' private writer internals) and ``errors``.
"""
