# The two commands of the README: `make demo` and `make test`. Both install what they
# need first (scripts/setup.sh is idempotent).
SHELL := /bin/bash
ENV := source scripts/env.sh &&

.PHONY: setup demo test build

setup:
	@scripts/setup.sh

build: setup
	@$(ENV) cargo build --release --workspace

demo: setup
	@scripts/demo.sh

test: setup
	@scripts/test.sh
