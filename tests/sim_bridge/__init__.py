"""Tests of sim_bridge/: the plant, its compiled twin, the sensor, the bridge node."""
