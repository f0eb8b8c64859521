"""Benchmarks of the sim: `pingpong` (bare rclpy baseline) and `sim_bench` (plant + lockstep)."""
