"""Tests of firmware_model/: the fixed-point firmware, its laws, node, calibration, XCP slave."""
