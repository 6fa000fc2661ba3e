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

# Two phases: the CPU-bound tests on both cores, then the wall-clock ones (mostly asleep at 1x) side by side,
# so that no timing test shares the machine with a CPU-bound one. Module-scoped flights stay on one worker
# (loadscope; loadgroup with xdist_group marks), else each worker would fly them again. Exit 5 (nothing selected)
# is not a failure.
test: $(STAMP)
	$(BIN)/python -m pytest -n 2 --dist loadscope -m "not wall" $(ARGS) || [ $$? -eq 5 ]
	$(BIN)/python -m pytest -n 2 --dist loadgroup -m wall $(ARGS) || [ $$? -eq 5 ]

bench: $(STAMP)
	for f in bench/*.py; do $(BIN)/python $$f || exit 1; done

clean:
	rm -rf $(VENV) runs
