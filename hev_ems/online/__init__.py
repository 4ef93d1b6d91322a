"""The online layer (pure core, no ROS).

Receding-horizon supervisor, input assembly, node runtime, strategies, the simulated vehicle bus,
closed-loop drives and tuning.
"""
