# make test: set up .venv (Python 3.11) and run the whole suite; make demo: the main job.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
TEST_STAMP := $(VENV)/.test-installed-stamp

.PHONY: setup test demo bench lint typecheck clean

setup: $(STAMP)

$(STAMP): setup.cfg setup.py pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@$(BIN)/python -c 'import sys; v = sys.version_info[:2]; sys.exit(0 if v == (3, 11) else f"donkey-l2d needs Python 3.11 (donkeycar 5.3.0: <3.12), .venv has {v}; rm -rf .venv and run make PYTHON=/path/to/python3.11")'
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e .
	@touch $@

# what the tests need beyond the package (pytest, linters, hypothesis, Ray, the fakes' deps):
# only make test installs them, so make demo's first run does not wait for them
$(TEST_STAMP): $(STAMP)
	$(BIN)/python -m pip install -q -e '.[test]'
	@touch $@

lint: typecheck
	$(BIN)/ruff check donkey_l2d tests templates examples

# the whole package; [tool.mypy]
typecheck: $(TEST_STAMP)
	$(BIN)/python -m mypy

test: lint
	@command -v mosquitto >/dev/null || test -x /usr/sbin/mosquitto || echo "make test: no mosquitto here, so the tests against a real broker are skipped (apt-get install mosquitto; .ci/run installs it)"
	$(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/donkey-l2d demo

bench: $(STAMP)
	$(BIN)/donkey-l2d bench sim --json

clean:
	rm -rf $(VENV) build *.egg-info runs
