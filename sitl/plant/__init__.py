"""The simulated airframe on its 3-DOF rig: pure models stepped by the caller."""
