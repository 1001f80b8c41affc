"""Tests of host/nodes/: node programs, the wall-clock loop, scheduling, the logger."""
