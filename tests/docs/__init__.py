"""The documentation's checks: the README's shape, generated copies equal to their source."""
