# Everything a fresh machine needs: `make demo` runs the main job, `make test` the tests.
# Both install from the lock (requirements/*.txt, exported from uv.lock: exact versions with
# hashes); docs/development.md says how the lock is made and kept.
PYTHON ?= python3
VENV   ?= .venv
BIN     = $(VENV)/bin
LATEST ?= .venv-latest
OUT    ?= out/wang2011
JOBS   ?= 2
REQ     = requirements
# exact pins with hashes: nothing outside the lock gets in (every dependency is listed, hence --no-deps);
# pip byte-compiles at install (~30 s of one core): not skipped, since where PYTHONDONTWRITEBYTECODE
# is set (as on this project's machines) every process would compile numpy and scipy again
LOCKED  = $(BIN)/python -m pip install --quiet --require-hashes --no-deps
# the project itself, from the source tree, with the build backend the bootstrap step pinned
PROJECT = $(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
# an editable install is never byte-compiled by pip, and PYTHONDONTWRITEBYTECODE keeps Python
# from caching it: compile flotilla's own source once (~0.1-0.2 s of every process started)
COMPILE = $(BIN)/python -m compileall -q src
UV_EXPORT = $(BIN)/uv export --frozen --no-emit-project --no-default-groups --format requirements-txt --quiet

.PHONY: demo test test-latest install install-test install-bench lint lint-only pytest-only bench lock clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(LOCKED) -r $(REQ)/bootstrap.txt

install: $(BIN)/python
	$(LOCKED) -r $(REQ)/demo.txt
	$(PROJECT)
	$(COMPILE)

install-test: $(BIN)/python
	$(LOCKED) -r $(REQ)/test.txt
	$(PROJECT)
	$(COMPILE)
	$(BIN)/python scripts/check_lock.py $(REQ)/bootstrap.txt $(REQ)/test.txt

install-bench: $(BIN)/python
	$(LOCKED) -r $(REQ)/bench.txt
	$(PROJECT)
	$(COMPILE)

demo: install
	$(BIN)/flotilla reproduce wang2011 --out $(OUT)
	@echo "report: $(OUT)/report.md"

lint: install-test
	@$(MAKE) --no-print-directory lint-only

lint-only:
	$(BIN)/ruff check src tests examples scripts
	$(BIN)/mypy
	$(BIN)/lint-imports

pytest-only:
	$(BIN)/python -m pytest -q -n $(JOBS) --dist loadgroup

# the lint tools beside pytest: mypy's ~30 s of one core fit beside the two xdist workers, which
# leave about a quarter of the machine idle while they wait on the processes the tests start
test: install-test
	@$(MAKE) --no-print-directory -j2 lint-only pytest-only

# The same suite on the newest releases pyproject allows, in a venv of its own made anew each
# time, so that a break from a new release shows up here before a user meets it. Not in CI.
test-latest:
	rm -rf $(LATEST)
	$(PYTHON) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install --quiet --upgrade pip
	$(LATEST)/bin/python -m pip install --quiet --upgrade --upgrade-strategy eager -e ".[test]"
	@$(MAKE) --no-print-directory lint-only pytest-only VENV=$(LATEST)

# Regenerate the lock from pyproject after a dependency changed there (pins that still fit stay);
# `make lock UPGRADE=1` moves every pin to the newest release pyproject allows.
lock: $(BIN)/python
	$(LOCKED) -r $(REQ)/lock.txt
	$(BIN)/uv lock $(if $(UPGRADE),--upgrade)
	$(UV_EXPORT) --only-group bootstrap -o $(REQ)/bootstrap.txt
	$(UV_EXPORT) --only-group lock -o $(REQ)/lock.txt
	$(UV_EXPORT) --extra nlp -o $(REQ)/demo.txt
	$(UV_EXPORT) --extra test -o $(REQ)/test.txt
	$(UV_EXPORT) --extra nlp --extra peers -o $(REQ)/bench.txt

bench: install-bench
	$(BIN)/flotilla bench --out out/bench

clean:
	rm -rf $(VENV) $(LATEST) out build *.egg-info src/*.egg-info
