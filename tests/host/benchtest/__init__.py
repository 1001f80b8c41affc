"""Tests of host/benchtest/: bench files, the bench API, the pytest plugin, the shipped suite."""
