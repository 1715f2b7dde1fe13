"""Benchmark suites on the public datasets: the sequences by name (``catalog``), their download
(``download``), suites of runs spread over Ray (``suite``) and the result tables beside the
published numbers (``tables``, ``published.json``)."""
