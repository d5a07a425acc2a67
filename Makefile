# The commands of the README: `make demo`, `make test`, `make test-viz` and
# `make check-realsense`. Each script
# first runs scripts/setup.sh, which installs what is missing and is a no-op otherwise.
SHELL := /bin/bash

.PHONY: setup demo test test-viz check-realsense experiments

setup:
	@scripts/setup.sh

demo:
	@scripts/demo.sh

test:
	@scripts/test.sh

test-viz:
	@scripts/test-viz.sh

check-realsense:
	@scripts/check-realsense.sh

experiments:
	@scripts/experiments.sh
