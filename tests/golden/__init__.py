"""The recorded traces and metrics (golden.json, make_golden.py) and the test that holds the
bench to them."""
