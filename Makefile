# The README's two commands live here:  `make reproduce`  and  `make test`.
# Both set everything up on a fresh machine (virtual environment, packages, system libraries).
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
OUT    ?= out
SEEDS  ?= 20

.PHONY: setup reproduce walk test test-fast lint docs bench clean

$(BIN)/rimless: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	@touch $@

setup: $(BIN)/rimless
	@if [ -x scripts/install-system-deps.sh ]; then scripts/install-system-deps.sh; fi

## the main job: the paper's 2D study (Section 4) reproduced with statistics
reproduce: setup
	$(BIN)/rimless reproduce 2d --seeds $(SEEDS) --out $(OUT)/reproduce-2d --workers 2

## one 20-step output-zeroing walk with its figure and animation
walk: setup
	@mkdir -p $(OUT)
	$(BIN)/rimless walk --preset paper-2d --controller ozc --plot $(OUT)/walk-ozc.png \
		--animate $(OUT)/walk-ozc.gif

## ruff, the import contracts of pyproject.toml ([tool.importlinter]), then the tests on every
## core (pytest-xdist; a test module's tests stay on one worker, sharing its fixtures); the tests
## include the documentation site's strict build with its tutorials executed (tests/test_docs.py)
test: setup
	$(BIN)/ruff check .
	$(BIN)/lint-imports --no-cache
	$(BIN)/pytest -q -ra -n auto --dist loadscope

test-fast: setup
	$(BIN)/pytest -q -m "not slow"

lint: setup
	$(BIN)/ruff check .
	$(BIN)/lint-imports --no-cache

## the documentation site into site/ (strict: a warning fails it; the tutorials run)
docs: setup
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

bench: setup
	$(BIN)/rimless bench

clean:
	rm -rf $(VENV) $(OUT) build site dist *.egg-info src/*.egg-info
