# make demo / make test: each sets itself up from nothing (virtual environment + install).
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# the suite runs on this many processes (pytest-xdist; 0 runs it in this one)
TEST_WORKERS ?= 2

.PHONY: test demo install clean bench

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

test: $(STAMP)
	MPLBACKEND=Agg $(PY) -m pytest -n $(TEST_WORKERS) --dist worksteal

demo: $(STAMP)
	MPLBACKEND=Agg $(VENV)/bin/uavplan demo --out out

bench: $(STAMP)
	$(PY) benchmarks/run.py

clean:
	rm -rf $(VENV) out .pytest_cache
