"""Scenarios: the data a bench run is made of (:mod:`host.scenarios.scenario`: the TOML
format, loaded, checked and resolved) and the shipped ones (``*.toml`` beside it)."""
