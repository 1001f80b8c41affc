"""Hostile input: bad frames, files, numbers and random input get one line, never a crash."""
