"""Reference controllers of the benchmark, as policies with the SB3-style predict interface."""
