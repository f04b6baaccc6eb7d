"""Bridges from a running swarm to other middleware: processes of their own that join a
run's router with a credential that may only read (`formation bridge ros2`, docs/ros2.md)."""
