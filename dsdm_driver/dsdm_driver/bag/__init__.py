"""rosbag2-compatible MCAP bags without rosbag2: the format once, and the record / replay / info /
report programs.

Pure modules (no rclpy import): `schema` (ros2msg schema text, type hashes, type import),
`metadata` (metadata.yaml v4..v9, QoS encoding), `writer` (BagWriter), `reader` (open_bag, Bag),
`analysis` (report figures from a bag). ROS programs: `record`, `replay`, `info`, `report`.
The rosbag2 (Jazzy) format facts followed here: README.md of this folder, "Format facts";
`python -m bench.bag` (test/) measures the recorder.
"""
