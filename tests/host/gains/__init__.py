"""Tests of host/gains/: units, rules, the XCP client, the DAQ master, the journal, the A2L."""
