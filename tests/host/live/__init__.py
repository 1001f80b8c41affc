"""Tests of host/live/: the live page, its sessions, stream, taps and UDP."""
