# The two things a user runs. Both set everything up first (idempotent, seconds when nothing changed).
.PHONY: setup demo test bench

setup:
	@scripts/bootstrap.sh

demo: setup
	@.venv/bin/ct-demo

test: setup
	@.venv/bin/python -m pytest

bench: setup
	@.venv/bin/ct-bench
