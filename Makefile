# The two set-up commands of the README: `make demo` and `make test`.
# Each one creates or refreshes .venv (pinned by requirements/constraints.txt) and then runs.
VENV := .venv
PY := $(VENV)/bin/python

.PHONY: demo test lint typecheck format venv

venv:
	@bash scripts/ensure-venv.sh

demo: venv
	$(VENV)/bin/geoloc demo --out demo-out

lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

typecheck: venv
	$(VENV)/bin/mypy

test: lint typecheck
	$(PY) -m pytest -n 2 -q

format: venv
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .
