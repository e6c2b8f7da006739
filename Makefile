# The two things a user runs. Both set everything up first (idempotent, seconds when nothing changed).
.PHONY: setup demo test bench

setup:
	@scripts/bootstrap.sh

demo: setup
	@.venv/bin/ct-demo

# Two pytest workers, each taking whole test files (module fixtures such as the colcon build run once).
TEST_WORKERS ?= 2
test: setup
	@.venv/bin/python -m pytest -n $(TEST_WORKERS) --dist loadfile

bench: setup
	@.venv/bin/ct-bench
