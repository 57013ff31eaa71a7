# Two entry points: `make train` and `make test`. Each creates or refreshes .venv first.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
TORCH_VERSION ?= 2.13.0
# PyTorch's CPU wheels, searched as an extra index beside the ones pip is configured with, so
# that torch==$(TORCH_VERSION) resolves to the CPU build (2.13.0+cpu sorts above PyPI's
# CUDA build). Where that index cannot be reached pip warns and goes on with its own
# indexes; if it fails outright the second command installs from those alone.
# TORCH_INDEX= (empty) skips it.
TORCH_INDEX ?= https://download.pytorch.org/whl/cpu

.PHONY: train test lint venv

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==$(TORCH_VERSION) \
		$(if $(TORCH_INDEX),--extra-index-url $(TORCH_INDEX)) \
		|| $(PY) -m pip install -q torch==$(TORCH_VERSION)
	$(PY) -m pip install -q -e '.[dev]'
	$(PY) -m colloidnav.precompile
	touch $(STAMP)

venv: $(STAMP)

train: $(STAMP)
	$(VENV)/bin/colloidnav train $(ARGS)

test: $(STAMP)
	$(VENV)/bin/ruff check colloidnav common services tests
	$(VENV)/bin/mypy
	$(PY) -m pytest -q $(PYTEST_ARGS)

lint: $(STAMP)
	$(VENV)/bin/ruff check colloidnav common services tests
