"""Tests of dbc/: the DBC, its generated codec, the E2E rule."""
