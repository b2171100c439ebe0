"""What a run achieved: metrics from its trace, result.json, figures."""
