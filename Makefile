# Two commands do all the set-up on a machine that has only Python:
#   make demo   -- the main job (reproduces the paper's results)
#   make test   -- installs everything and runs the whole test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
# numba compiles and caches the kernels the everyday commands use, once (`confaudit kernels
# --build`); after an edit numba recompiles only the kernels of the edited file, when used
KERNELS := $(VENV)/.kernels

.PHONY: demo check test lint typecheck bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -qq --upgrade pip
	$(BIN)/python -m pip install -qq -e '.[dev,dask,control]'
	@# an editable install leaves src uncompiled, and with PYTHONDONTWRITEBYTECODE set every
	@# start would compile it again (a tenth of a second of each command's start-up)
	$(BIN)/python -m compileall -q src
	touch $(STAMP)

$(KERNELS): $(STAMP)
	$(BIN)/confaudit kernels --build
	touch $(KERNELS)

demo: $(STAMP) $(KERNELS)
	$(BIN)/confaudit demo --out demo-out

test: $(STAMP) $(KERNELS)
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check src tests bench
	$(BIN)/ruff format --check src tests bench

typecheck: $(STAMP)
	$(BIN)/mypy

clean:
	rm -rf $(VENV) build dist src/*.egg-info .pytest_cache .mypy_cache .ruff_cache
