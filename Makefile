# safelearn: `make demo` and `make test` are the whole set-up.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test bench lint urdf clean

$(STAMP): pyproject.toml setup.py safelearn/learners/_single.c constraints.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[test]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/safelearn demo --out runs/demo

test: $(STAMP)
	$(PY) -m ruff check safelearn tests examples
	$(PY) -m mypy
	$(PY) -m pytest -q -n 2

bench: $(STAMP)
	$(PY) -m pip install -q -c constraints.txt -e '.[bench]'
	$(VENV)/bin/safelearn bench all --out reports/
	$(VENV)/bin/safelearn bench certify --trials 10 --noise-mm 0.05 --out reports/
	$(VENV)/bin/safelearn bench certify --faults --trials 200 --out reports/

lint: $(STAMP)
	$(PY) -m ruff check safelearn tests examples

urdf: $(STAMP)
	$(VENV)/bin/safelearn urdf --all

clean:
	rm -rf $(VENV) runs .pytest_cache
