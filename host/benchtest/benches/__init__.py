"""Example bench files shipped with pneubench (``pneubench test --bench NAME``)."""
