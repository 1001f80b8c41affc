"""Bench tests: a firmware's requirements as pytest tests, run unchanged on every bench.

A room of its own above :mod:`host.bench` (and below :mod:`host.commands`): the bench file
(:mod:`~host.benchtest.benchfile`), the test's bench and its API in the DBC's terms
(:mod:`~host.benchtest.session`, :mod:`~host.benchtest.xcp`), the requirements a team
keeps (:mod:`~host.benchtest.requirements`), the reports (:mod:`~host.benchtest.report`)
and the pytest plugin that ties them together (:mod:`~host.benchtest.plugin`, a
``pytest11`` entry point).  The shipped suite of the firmware's requirements and the
example bench files are package data (``suite/``, ``benches/``):
``pneubench test --init DIR`` copies them for a team to start from.

Nothing is imported here: pytest loads the plugin in every run of this environment, and
the bench (numpy, the plant, cantools) loads only when a test asks for one.
"""
