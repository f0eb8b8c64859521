"""The benchmarks (`make bench`; not tests, not installed): they start the real nodes and report
figures beside a baseline measured in the same run. `python -m bench` runs them all."""
