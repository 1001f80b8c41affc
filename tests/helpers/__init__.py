"""Helpers the tests share: the C twin runner, process helpers, the float reference laws."""
