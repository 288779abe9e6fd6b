# Two commands: `make demo` and `make test`. Both create (or reuse) the virtual
# environment in .venv on Python 3.11 and install the pinned dependencies once;
# the stamp file makes a second run skip the install unless a requirements file
# or setup.py changed.
PYTHON ?= python3.11
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out

.PHONY: demo test test-fast lint bench clean venv

lint: $(STAMP)
	$(BIN)/python -m ruff check creps_ros test

venv: $(STAMP)

$(STAMP): requirements.txt requirements-test.txt setup.py setup.cfg package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip==25.3 setuptools==80.9.0
	$(BIN)/python -m pip install --quiet -r requirements.txt -r requirements-test.txt
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m creps_ros demo --out $(OUT)/demo

test: $(STAMP)
	$(BIN)/python -m ruff check creps_ros test
	$(BIN)/python -m pytest

# the developer's inner loop: lint and every test not marked slow (multi-process graphs,
# full simulated episodes); CI runs the whole suite with `make test`
test-fast: $(STAMP)
	$(BIN)/python -m ruff check creps_ros test
	$(BIN)/python -m pytest -m "not slow"

bench: $(STAMP)
	$(BIN)/python -m creps_ros.bench.dual

clean:
	rm -rf $(VENV) $(OUT) build *.egg-info
