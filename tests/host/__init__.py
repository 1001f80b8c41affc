"""Tests of host/: a folder per room; host's top-level modules (scenario, jsonfile) here."""
