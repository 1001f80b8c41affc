"""Tests of host/analysis/: traces, metrics, schema, verdicts, exports, figures."""
