"""The firmware's requirements as bench tests: a suite a team copies (``pneubench test --init``)."""
