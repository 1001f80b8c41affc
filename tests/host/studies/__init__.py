"""Tests of host/studies/: tune, sweep, compare, identify, learn."""
