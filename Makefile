# The two commands of the README. Each creates .venv when it is missing and installs the project.
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.skyfix-installed
PYTEST_ARGS ?=

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -e '.[test,dev]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/skyfix demo

test: $(STAMP)
	$(VENV)/bin/ruff check fusion frontend backend tests benchmarks
	$(VENV)/bin/mypy fusion frontend backend
	$(PY) -m pytest -q $(PYTEST_ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check fusion frontend backend tests benchmarks
	$(VENV)/bin/mypy fusion frontend backend

bench: $(STAMP)
	$(VENV)/bin/skyfix bench

clean:
	rm -rf $(VENV) demo-out .pytest_cache
