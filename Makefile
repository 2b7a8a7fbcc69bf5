# `make check` runs what CI runs (.ci/run): install, lint, format check, tests.
.PHONY: check test lint
check:
	bash .ci/run
test:
	.venv/bin/python -m pytest
lint:
	.venv/bin/ruff check . && .venv/bin/ruff format --check .
