"""Tests of host/studies/faults/: the fault experiments, measured on the bench."""
