"""Tests of host/design/: the paper's design conditions and the learning ILC's check."""
