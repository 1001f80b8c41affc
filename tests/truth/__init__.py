"""The bench tells the truth: results, verdicts and outputs say what happened in a run."""
