"""The physics of one run: configuration, the robot, the reference, the controller, the
barriers, the safety filter and the simulator (docs/architecture.md). Imports nothing above it."""
