"""Random input never raises out of a node or a loader (issue 12, fuzzing).

A few hundred Hypothesis cases per target (host/studies/faults/fuzz.py); the long
runs, 10^5 cases per target, are benchmarks/fuzz.py.
"""

from __future__ import annotations

import pytest
from hypothesis import given

from host.studies.faults import fuzz
from tests.helpers.hyp import heavy, light

STRATEGIES = fuzz.strategies()


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(fuzz.TARGETS))
def test_target_answers_only_as_documented(name: str) -> None:
    target = fuzz.TARGETS[name]

    @(heavy if name in ("trace", "plant", "firmware") else light)
    @given(STRATEGIES[name])
    def run(case) -> None:  # noqa: ANN001
        target(case)

    run()
