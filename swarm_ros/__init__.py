"""Glue between the pure laws and rclpy: DDS environment, topic names, QoS, message conversions,
parameter defaults. The only place that knows message field layouts."""
