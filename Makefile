# Two commands on a fresh machine: `make demo` and `make test`. Both create .venv when it is missing.
VENV ?= .venv
PY := $(VENV)/bin/python
DEMO := runs/demo-$(shell date +%Y%m%d-%H%M%S)

.PHONY: demo test bench docs clean-venv

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	# torch first, pinned: an open range would pull a multi-GB CUDA build.
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e ".[test]"
	touch $@

demo: $(VENV)/.installed
	$(VENV)/bin/softac train pendulum --run-dir $(DEMO)
	$(VENV)/bin/softac eval $(DEMO) --episodes 10
	$(VENV)/bin/softac plot $(DEMO) --out $(DEMO)/curves.png

test: $(VENV)/.installed
	$(PY) -m pytest -q

# The documentation site into site/, strictly (a broken link or a missing page stops it); the test extra has MkDocs.
docs: $(VENV)/.installed
	NO_MKDOCS_2_WARNING=1 $(VENV)/bin/mkdocs build --strict

bench: $(VENV)/.installed
	$(PY) -m pip install -q torch==2.13.0 -e ".[bench]"
	$(PY) bench/speed.py

clean-venv:
	rm -rf $(VENV)
