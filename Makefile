# The two commands of the README:  `make demo` (the main job)  and  `make test` (the test suite).
# Both create the virtual environment in .venv when it is missing.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= runs/demo

.PHONY: demo test test-slow bench venv clean

venv: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@touch $@

demo: venv
	$(VENV)/bin/ego3rt demo --out $(OUT)

test: venv
	$(PY) -m pytest

test-slow: venv
	$(PY) -m pytest -m slow

bench: venv
	$(PY) benchmarks/run_all.py

clean:
	rm -rf $(VENV) runs
