"""Numeric planning algorithms of uavplan: scenario, steering, allocation, estimation, simulation."""
