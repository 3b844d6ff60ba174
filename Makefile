# The README's two commands: `make train` and `make test`. Both create .venv and install on first use.
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.unipad-installed
# GPU users: TORCH_SPEC="torch==2.13.0 --index-url <your CUDA wheel index>" make train (or install torch first).
TORCH_SPEC ?= torch==2.13.0
ARGS ?=
PYTEST_ARGS ?=
# one pytest-xdist worker per core (at most 4); idle workers steal queued tests (balances the long integration
# files better than whole files per worker: 6 min 23 s vs 6 min 51 s); `PYTEST_XDIST=-n0 make test` runs serially
PYTEST_XDIST ?= -n auto --maxprocesses 4 --dist worksteal

.PHONY: install train test bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install -q $(TORCH_SPEC)
	$(PY) -m pip install -q -e ".[dev,nuscenes]"
	touch $@

train: $(STAMP)
	$(PY) train.py $(ARGS)

test: $(STAMP)
	$(PY) -m pytest -q $(PYTEST_XDIST) $(PYTEST_ARGS)

bench: $(STAMP)
	$(PY) benchmarks/render.py
	$(PY) benchmarks/data.py

clean:
	rm -rf outputs multirun .pytest_cache
