"""The in-process half of `colloidnav bench chaos`: this folder goes first on the PYTHONPATH
of the run the benchmark starts, so that every process of that run imports its
`sitecustomize` at start-up (and no other process does)."""
