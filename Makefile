# The two commands of the README: `make demo` and `make test`. Each script first runs
# scripts/setup.sh, which installs what is missing and is a no-op otherwise.
SHELL := /bin/bash

.PHONY: setup demo test experiments

setup:
	@scripts/setup.sh

demo:
	@scripts/demo.sh

test:
	@scripts/test.sh

experiments:
	@scripts/experiments.sh
