"""The suite: a folder per package it tests (tests/dbc/, tests/host/<room>/, ...), and the
cross-cutting checks named by what they check (golden/, truth/, hostile/, docs/, style/)."""
