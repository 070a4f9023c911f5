# relight: `make demo` runs the main job on the built-in demo; `make test` runs every test.
# Both set up what they need (a venv in .venv with the pip packages of pyproject.toml).
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.relight-installed

.PHONY: demo test setup clean rules fuzz

setup: $(STAMP)

$(STAMP): pyproject.toml tools/setup.sh
	PYTHON=$(PYTHON) VENV=$(VENV) bash tools/setup.sh
	touch $@

demo: $(STAMP)
	$(VENV)/bin/relight demo -o out/demo --size tiny
	@echo "open out/demo/index.html"

test: $(STAMP)
	$(PY) -m pytest -q

# A longer fuzz campaign than make test's short run: FUZZ_SECONDS per harness (fuzz/run.py).
FUZZ_SECONDS ?= 600
fuzz: $(STAMP)
	nice -n 10 $(PY) -m fuzz.run --seconds $(FUZZ_SECONDS)

rules: $(STAMP)
	$(PY) -m relight.codes > spec/rules.md

clean:
	rm -rf out .pytest_cache
