# The two commands of the README:  `make demo` (the main job)  and  `make test` (the test suite).
# Both create the virtual environment in .venv when it is missing.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= runs/demo

.PHONY: demo test test-slow bench venv constraints clean

venv: $(VENV)/.installed

# Exact versions from constraints.txt (the ranges that work are in pyproject.toml).
$(VENV)/.installed: pyproject.toml constraints.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -c constraints.txt -e '.[test]'
	@touch $@

demo: venv
	$(VENV)/bin/ego3rt demo --out $(OUT)

test: venv
	$(PY) -m pytest

test-slow: venv
	$(PY) -m pytest -m slow

bench: venv
	$(PY) benchmarks/run_all.py

# Re-pin constraints.txt to what the venv holds (after changing pyproject.toml and reinstalling).
constraints: venv
	{ sed -n '1,3p' constraints.txt; $(PY) -m pip freeze --exclude-editable | grep -v '^ego3rt'; } > constraints.txt.new
	mv constraints.txt.new constraints.txt

clean:
	rm -rf $(VENV) runs
