"""Tests of host/interfaces/: inprocess, peers, faulty, fault specs, SocketCAN."""
