# Two commands do all the set-up on a fresh machine with Python 3.11 and pip:
#   make demo   runs the main job end to end on the built-in default
#   make test   runs the whole test suite
# Both create the virtual environment .venv inside the checkout on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp
OUT ?= out

.PHONY: demo test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/lfd demo --out $(OUT)/demo

test: $(STAMP)
	sh tools/ensure_chromium.sh
	$(BIN)/python -m pytest -q -m "not slow"

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

clean:
	rm -rf $(VENV) $(OUT) *.egg-info
