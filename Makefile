# Two entry points for a fresh machine: `make circle` and `make test`.
# Each creates .venv and installs the project on first use.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: circle step test bench clean

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip
	$(BIN)/pip install -e '.[test]'
	touch $(STAMP)

circle: $(STAMP)
	$(BIN)/python -m services.launch circle $(ARGS)

step: $(STAMP)
	$(BIN)/python -m services.launch step $(ARGS)

# The tests that judge time alone, then the 1x flights (mostly asleep) with the CPU-bound tests beside them at idle
# priority, so that the flights' deadlines see an idle machine (tests/helpers/suite.py, docs/testing.md). ARGS go
# to every phase.
test: $(STAMP)
	$(BIN)/python -m tests.helpers.suite $(ARGS)

bench: $(STAMP)
	for f in bench/*.py; do $(BIN)/python $$f || exit 1; done

clean:
	rm -rf $(VENV) runs
