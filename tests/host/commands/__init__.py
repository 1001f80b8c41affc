"""Tests of host/commands/: the CLI's help and messages."""
