"""DSDM simulated plant, sim node and experiment runner."""
