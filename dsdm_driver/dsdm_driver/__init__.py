"""DSDM actuator driver: model, shift controller, 1 kHz node, bag tools."""
