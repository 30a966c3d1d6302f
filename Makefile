# Two commands do all set-up on a fresh machine with Python >= 3.11 and pip:
#   make demo   create .venv, install rvc-bt, run the cannulation tree on the embedded simulator
#   make test   create .venv, install rvc-bt with dev tools, run ruff, mypy and the test suite
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
PYTEST_ARGS ?=

.PHONY: demo test lint typecheck install clean browser-deps bench-micro

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# The demo's own verdict (exit 1: the procedure failed on this eye) is printed, not turned into make's error;
# bad input (2) or a crash still fails.
demo: $(STAMP)
	$(BIN)/rvc-bt run trees/cannulation.yaml || test $$? -eq 1

lint: $(STAMP)
	$(BIN)/ruff check rvc_bt sim drivers tests

typecheck: $(STAMP)
	$(BIN)/mypy

test: lint typecheck
	$(BIN)/pytest $(PYTEST_ARGS); status=$$?; \
	  if [ $$status -eq 5 ]; then echo "pytest collected no tests"; exit 0; fi; exit $$status

# Per-call timings of the hot paths (codec, render, tissue step, tip tracker, NCC, CNN): the suite's
# pytest-benchmark tests, which `make test` runs once each as plain checks. Compare medians within one run.
bench-micro: $(STAMP)
	$(BIN)/pytest -q --benchmark-enable --benchmark-only --benchmark-columns=min,median,mean,max,rounds \
	  --benchmark-sort=name tests/

# The web console's browser tests: Debian chromium + node, and playwright-core from npm (never a browser
# download). Without them those tests skip and say why.
browser-deps:
	@missing=""; \
	  command -v chromium >/dev/null || missing="$$missing chromium"; \
	  command -v dot >/dev/null || missing="$$missing graphviz"; \
	  command -v npm >/dev/null || missing="$$missing nodejs npm"; \
	  if [ -n "$$missing" ]; then echo "installing:$$missing"; \
	    apt-get update && apt-get install -y --no-install-recommends $$missing; fi
	npm ci --prefix tests/browser --no-audit --no-fund

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache
